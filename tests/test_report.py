"""`vla-sct report`: every table block in docs/results.md is what its committed result folder gives,
and the report refuses a summary that its episodes do not give."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from sct_core.evaluation.paired import paired_stats, paired_to_json
from sct_core.evaluation.report import (
    doc_blocks,
    main,
    replace_block,
    report_markdown,
)
from sct_core.evaluation.tables import aggregate, stats_to_json

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "results.md"


def test_every_table_in_results_md_matches_its_committed_summary():
    blocks = doc_blocks(DOC.read_text())
    assert blocks, "docs/results.md has no <!-- report: ... --> block"
    for name, body in blocks:
        folder = ROOT / name
        assert (folder / "summary.json").exists(), f"{name}: no committed summary.json"
        assert (folder / "episodes.jsonl.gz").exists(), f"{name}: no committed episodes.jsonl.gz"
        assert body == report_markdown(folder, name), (
            f"{name}: run `vla-sct report {name} --doc docs/results.md`"
        )


def _episodes() -> list[dict]:
    out = []
    for row, results in (("none", "SFSFFSSF"), ("ab", "SSSFFSSS"), ("all", "SFFFFSSF")):
        for i, r in enumerate(results):
            out.append(
                {
                    "row": row,
                    "env": "embedded",
                    "suite": "spatial" if i < 4 else "object",
                    "task_id": i % 2,
                    "init_state": i // 2,
                    "seed": 100 + i,
                    "protocol": "first-success",
                    "episode_id": f"e{i}-{row}",
                    "outcome": "success" if r == "S" else "failure",
                    "steps": 50 + 10 * i,
                    "wall_time_s": 1.0 + 0.1 * i,
                    "gate_activated": row != "none" and i % 2 == 0,
                    "perturbed_steps": 3 if row != "none" and i % 2 == 0 else 0,
                    "self_stopped": row == "all" and i == 1,
                    "early_stop": row == "all" and i == 1,
                }
            )
    return out


def _folder(tmp_path: Path, episodes: list[dict], **change) -> Path:
    folder = tmp_path / "result"
    folder.mkdir()
    summary = {
        "command": "vla-sct eval --suite all",
        "rows": stats_to_json(aggregate(episodes, baseline="none")),
        "paired": paired_to_json(paired_stats(episodes)),
        **change,
    }
    (folder / "summary.json").write_text(json.dumps(summary))
    with gzip.open(folder / "episodes.jsonl.gz", "wt") as f:
        f.writelines(json.dumps(e) + "\n" for e in episodes)
    (folder / "provenance.json").write_text(
        json.dumps({"commit": "abc1234", "started": "14:00", "ended": "14:30", "wall_min": 30})
    )
    return folder


def test_report_regenerates_tables_and_pngs(tmp_path, capsys):
    folder = _folder(tmp_path, _episodes())
    text = report_markdown(folder, "docs/results/x")
    assert text.startswith(
        "`vla-sct eval --suite all`\n\nRan at commit `abc1234`, 14:00 to 14:30 UTC (30 min)"
    )
    assert "| baseline | 50.0 / 1.00x | 50.0 / 1.00x | 50.0 / 1.00x |" in text
    assert "| average | A+B vs baseline | 8 | 4 | 2 | 0 | 2 | +25.0 [" in text
    assert "![paired differences](results/x/paired.png)" in text
    assert main([str(folder)]) == 0
    assert (folder / "paired.png").stat().st_size > 1000
    assert (folder / "results.md").read_text() == report_markdown(folder, folder.as_posix())
    assert "A+B vs baseline" in capsys.readouterr().out


def test_a_summary_its_episodes_do_not_give_is_refused(tmp_path, capsys):
    episodes = _episodes()
    folder = _folder(tmp_path, episodes)
    summary = json.loads((folder / "summary.json").read_text())
    summary["rows"][0]["successes"] += 1
    (folder / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ValueError, match="successes"):
        report_markdown(folder)
    assert main([str(folder)]) == 2
    assert "the episodes give" in capsys.readouterr().err


def test_doc_blocks_are_found_and_replaced(tmp_path):
    doc = (
        "intro\n<!-- report: docs/results/a -->\nold\n<!-- /report -->\n"
        "middle\n<!-- report: b -->\nx\n<!-- /report -->\n"
    )
    assert doc_blocks(doc) == [("docs/results/a", "old\n"), ("b", "x\n")]
    new = replace_block(doc, "docs/results/a", "new\n")
    assert doc_blocks(new) == [("docs/results/a", "new\n"), ("b", "x\n")]
    assert new.startswith("intro\n") and "middle" in new
    with pytest.raises(ValueError, match="no `<!-- report: c -->`"):
        replace_block(doc, "c", "y\n")
    folder = _folder(tmp_path, _episodes())
    md = tmp_path / "doc.md"
    md.write_text(f"# r\n<!-- report: {folder.as_posix()} -->\n<!-- /report -->\n")
    assert main([str(folder), "--doc", str(md)]) == 0
    assert doc_blocks(md.read_text()) == [(folder.as_posix(), report_markdown(folder, folder.as_posix()))]


def test_an_interrupted_run_reports_only_its_finished_rows(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    episodes = _episodes()
    kept = [e for e in episodes if e["row"] != "all"] + [e for e in episodes if e["row"] == "all"][:3]
    (out / "run.json").write_text(json.dumps({"rows": [["none", {}, {}], ["ab", {}, {}], ["all", {}, {}]]}))
    (out / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in kept))
    folder = tmp_path / "result"
    assert (
        main(
            [str(folder), "--from-run", str(out), "--commit", "abc", "--interrupted-command", "vla-sct eval"]
        )
        == 0
    )
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["rows_completed"], summary["rows_not_completed"]) == (["none", "ab"], ["all"])
    assert {r["row"] for r in summary["rows"]} == {"none", "ab"}
    text = report_markdown(folder)
    assert "Stopped before its end: rows none, ab finished; all did not (left out)." in text
    assert "VLA-SCT" not in text


def test_the_paper_comparison_rows_match_the_four_suite_summary():
    """The hand-laid 'paper beside ours' tables quote the committed four-suite run."""
    summary = json.loads((ROOT / "docs/results/tinyvla-all-first-success-n10-tuned/summary.json").read_text())
    rate = {(r["row"], r["suite"]): 100 * r["success_rate"] for r in summary["rows"]}
    suites = ("spatial", "object", "goal", "long", "average")
    lines = DOC.read_text().splitlines()

    def cells(prefix: str) -> list[str]:
        line = next(ln for ln in lines if ln.startswith(prefix))
        return [c.strip() for c in line.strip("|").split("|")]

    for prefix, row in (("| ours, tiny VLA |", "none"), ("| ours, tiny VLA + VLA-SCT |", "all")):
        quoted = [float(c) for c in cells(prefix)[1:6]]
        assert quoted == [round(rate[(row, s)], 1) for s in suites], prefix
    four = [float(c) for c in cells("| ours, four suites (300 per row) |")[1:5]]
    assert four == [round(rate[(row, "average")], 1) for row in ("none", "c", "ab", "all")]
    spatial = [float(c) for c in cells("| ours, spatial (80 episodes per row) |")[1:5]]
    assert spatial == [round(rate[(row, "spatial")], 1) for row in ("none", "c", "ab", "all")]
