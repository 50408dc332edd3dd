"""The `--from` page's way into the compare view without a browser, against a real `vla-sct eval`
folder and real viser servers on 127.0.0.1: a folder that cannot be read any more is one line on
the tab (no compare page, the app goes on), a pair opens on a compare page served on its own port
at its first difference (computed here from the states files), and the compare page stops with
the app (its port refuses connections afterwards). The browser flow is
tests/test_app_browser_pick_two.py."""

from __future__ import annotations

import socket

from test_app_from import folder  # noqa: F401 - a real 2-episode eval run with recorded states
from test_compare_browser import executed_actions, first_differing_step

from app.main import AppConfig, serve
from sct_core.evaluation.evaluated_episodes import list_episodes


def serving(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(2.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_the_marked_pair_opens_on_a_compare_page_that_stops_with_the_app(folder, tmp_path):  # noqa: F811
    a, b = list_episodes(folder)[::-1]  # not the page's first pair (episodes 0 and 1)
    cfg = AppConfig().replace(from_dir=folder, port=0, memory=tmp_path / "memory.npz", record="none")
    with serve(cfg) as (session, _url):
        tab = session.view.page.evaluated
        for side, line in (("A", a), ("B", b)):
            session.requests.request_redraw(lambda side=side, line=line: tab.set_pair(side, line))
        # the folder moved away after the page opened: one line on the tab, no compare page
        aside = folder.with_name(folder.name + "-moved")
        folder.rename(aside)
        try:
            session.requests.request_redraw(tab.open_compare)
            session.wait_idle()
        finally:
            aside.rename(folder)
        assert tab.compare_view.content.startswith("<small>cannot open the compare view: ")
        assert tab.link.page is None
        session.requests.request_step()  # the page goes on
        session.wait_idle()
        assert len(session.view.records) == 1
        # back in place: the pair opens at its first difference
        session.requests.request_redraw(tab.open_compare)
        session.wait_idle()
        port = tab.link.port
        assert f"on port {port}" in tab.compare_view.content and serving(port)
        compare = tab.link.page.compare
        compare.wait_idle()
        assert [t.line["episode_id"] for t in compare.tracks.values()] == [a["episode_id"], b["episode_id"]]
        want = first_differing_step(executed_actions(folder, a), executed_actions(folder, b))
        assert compare.first_diff == want
        assert compare.timeline.value == (0 if want is None else want + 1)
    assert not serving(port)
