"""Any two evaluated episodes from the `--from` page into the compare view, end to end in real
headless Chromium (Playwright, /usr/bin/chromium) against `vla-sct app --from` on a real ablation
`vla-sct eval` folder with recorded states: each episode picked under its own row filter and
marked as A or B in the page, **Compare A and B**, the link followed to the compare page, and
what that page shows (both episodes, the first difference and its scrubber mark, the step it
opens at) checked against values computed here from the two states files; a second pair reuses
the same compare page. Set VLA_SCT_DOC_SHOTS=docs to refresh docs/app-from-pick.png."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

pytest.importorskip("playwright")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("needs /usr/bin/chromium (apt-get install chromium)", allow_module_level=True)

from headless import dismiss_notifications, open_page  # noqa: E402
from playwright.sync_api import expect  # noqa: E402
from test_compare_browser import (  # noqa: E402
    SLOW_MS,
    executed_actions,
    first_differing_step,
    folder,  # noqa: F401 - the ablation run fixture (rows none, ab, c, all; 2 init states)
    pick,
    save_small,
)

from app.episode_labels import episode_label  # noqa: E402
from app.main import AppConfig, serve  # noqa: E402
from sct_core.episode_states import load_states  # noqa: E402
from sct_core.evaluation.evaluated_episodes import list_episodes  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def mark(page, row: str, line: dict, side: str) -> None:
    """As a user does: filter the list to the row, choose the episode, press "as A" / "as B"."""
    pick(page, "Row", row)
    pick(page, "Episode", episode_label(line))
    page.get_by_role("button", name=f"as {side}", exact=True).click()
    expect(page.get_by_text(f"{side}: {episode_label(line)}", exact=True)).to_be_visible(timeout=SLOW_MS)


def expected_view(run: Path, a: dict, b: dict) -> tuple[str, int]:
    """(the first-difference sentence, the page step the compare view opens at), from the states."""
    want = first_differing_step(executed_actions(run, a), executed_actions(run, b))
    if want is None:
        n = len(executed_actions(run, a))
        return f"the executed actions are the same in all {n} steps", 0
    return f"actions first differ at step {want + 1}", want + 1


def check_compare_page(cmp, run: Path, a: dict, b: dict) -> None:
    text, step = expected_view(run, a, b)
    expect(cmp.get_by_label("Episode A", exact=True)).to_have_value(episode_label(a), timeout=SLOW_MS)
    expect(cmp.get_by_label("Episode B", exact=True)).to_have_value(episode_label(b), timeout=SLOW_MS)
    expect(cmp.get_by_text(text, exact=False)).to_be_visible(timeout=SLOW_MS)
    for side, line in (("A", a), ("B", b)):  # each side names its episode id and where its steps came from
        source = cmp.get_by_text(f"{side} {line['episode_id']}: recorded states", exact=False)
        expect(source).to_be_visible(timeout=SLOW_MS)
    if step:
        expect(cmp.get_by_text(f"≠ {step}", exact=True)).to_be_visible(timeout=SLOW_MS)  # the scrubber's mark
    expect(cmp.get_by_role("slider")).to_have_attribute("aria-valuenow", str(step), timeout=SLOW_MS)
    n_a, n_b = (len(load_states(run / x["states"]["file"]).arrays["stop"]) for x in (a, b))
    where = f"showing step {step}: A after step {step} of {n_a}; B after step {step} of {n_b}"
    if step == 0:
        where = f"showing step 0: A after the reset (of {n_a} steps); B after the reset (of {n_b} steps)"
    expect(cmp.get_by_text(where)).to_be_visible(timeout=SLOW_MS)


def test_any_two_episodes_of_the_from_page_open_in_the_compare_view(folder, tmp_path):  # noqa: F811
    episodes = list_episodes(folder)
    by = {(e["row"], e["init_state"]): e for e in episodes}
    b = [e for e in episodes if e["row"] == "all" and e["gate_activated"]][-1]
    a = by[("none", b["init_state"])]  # the baseline twin: they part where the gate opened
    assert a is not episodes[0] and b is not episodes[1], "the page's first pair: marking unchecked"
    assert expected_view(folder, a, b)[1] > 1, "the twins differ from the first step: a weak check"
    # a second pair across rows and initial states
    a2, b2 = by[("c", 1 - b["init_state"])], by[("ab", b["init_state"])]
    cfg = AppConfig().replace(from_dir=folder, port=0, memory=tmp_path / "memory.npz", record="none")
    with serve(cfg) as (session, url), open_page(url, width=1400, height=1100) as page:
        dismiss_notifications(page)
        page.get_by_role("tab", name="Evaluated episodes").click()
        mark(page, "none", a, "A")
        mark(page, "all", b, "B")
        page.get_by_role("button", name="Compare A and B", exact=True).click()
        link = page.get_by_role("link", name="open the compare view")
        expect(link).to_be_visible(timeout=SLOW_MS)
        shots = os.environ.get("VLA_SCT_DOC_SHOTS")
        if shots:
            page.wait_for_timeout(2000)
            save_small(page, str(Path(shots) / "app-from-pick.png"))
        with page.context.expect_page(timeout=SLOW_MS) as opened:
            link.click()
        cmp = opened.value
        cmp.set_default_timeout(SLOW_MS)
        cmp.wait_for_selector("canvas", timeout=SLOW_MS)
        panel = session.view.page.evaluated.link.page.compare
        panel.wait_idle()
        check_compare_page(cmp, folder, a, b)
        assert [side.label.text for side in panel.scene.sides.values()] == [
            f"A · step {expected_view(folder, a, b)[1]}",
            f"B · step {expected_view(folder, a, b)[1]}",
        ]
        # another pair from the same --from page: the same compare page shows it
        port = session.view.page.evaluated.link.port
        mark(page, "c", a2, "A")
        mark(page, "ab", b2, "B")
        page.get_by_role("button", name="Compare A and B", exact=True).click()
        expect(page.get_by_text(f"on port {port}")).to_be_visible(timeout=SLOW_MS)
        panel.wait_idle()
        check_compare_page(cmp, folder, a2, b2)
    assert session.view.page.evaluated.link.page is None  # closed with the app
