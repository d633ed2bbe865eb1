"""experiments/FINDINGS.md, "Every exported run": the hand-kept table agrees with the exported runs in results/.

The table is what a reader compares seeds by, so a row that drifts from `results/` (a run re-exported, a row typed
wrong, a run exported and never listed) is a wrong claim. Each row is checked against the run's
`eval_final/summary.json`, `eval_final_sample/summary.json` and the two `extra` evaluations of the S3 models.
"""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FINDINGS = ROOT / "experiments" / "FINDINGS.md"
RESULTS = ROOT / "results"
TOL = 0.51  # the table rounds to whole points or one decimal


def _section() -> list[str]:
    text = FINDINGS.read_text().splitlines()
    start = text.index("## Every exported run")
    end = next((k for k in range(start + 1, len(text)) if text[k].startswith("## ")), len(text))
    return text[start:end]


def _rows() -> list[list[str]]:
    rows = []
    for line in _section():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and re.fullmatch(r"s\d", cells[1]) and cells[2].isdigit():
            rows.append(cells)
    return rows


def _nums(cell: str) -> list[float]:
    return [float(x) for x in cell.split("/")]


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _exported() -> set[tuple[str, str, int]]:
    runs = set()
    for summary in RESULTS.glob("train/*/*/seed*/eval_final/summary.json"):
        run = summary.parent.parent
        runs.add((run.parent.parent.name, run.parent.name, int(run.name.removeprefix("seed"))))
    return runs


@pytest.mark.skipif(not (RESULTS / "train").is_dir(), reason="no exported runs")
def test_every_exported_run_has_one_row_and_the_count_is_right():
    rows = [(a, s, int(k)) for a, s, k, *_ in _rows()]
    assert len(rows) == len(set(rows)), "a run is listed twice"
    exported = _exported()
    assert set(rows) == exported, (
        f"listed but not exported: {sorted(set(rows) - exported)}; exported but not listed: "
        f"{sorted(exported - set(rows))}"
    )
    counts = [int(m) for m in re.findall(r"(\d+) runs\)", "\n".join(_section()))]
    assert counts == [len(exported)], f"the section names {counts} runs, {len(exported)} are exported"


@pytest.mark.skipif(not (RESULTS / "train").is_dir(), reason="no exported runs")
@pytest.mark.parametrize("row", _rows(), ids=lambda r: f"{r[0]}-{r[1]}-seed{r[2]}")
def test_row_matches_the_exported_evaluations(row):
    approach, scenario, seed, final, sampled, extra12, extra100 = row
    run = RESULTS / "train" / approach / scenario / f"seed{seed}"
    s = _load(run / "eval_final" / "summary.json")
    assert _nums(final) == pytest.approx([s["success"], s["collision"], s["timeout"]], abs=TOL)

    sample = run / "eval_final_sample" / "summary.json"
    if sampled == "–":
        assert not sample.exists(), "the run has a sampled evaluation the table does not show"
    else:
        assert float(sampled) == pytest.approx(_load(sample)["success"], abs=TOL)

    for cell, trials in ((extra12, 3), (extra100, 25)):
        extra = RESULTS / "eval" / approach / "extra" / f"seed{seed}_t{trials}" / "summary.json"
        if scenario != "s3":
            assert cell == ""
        elif cell or extra.exists():
            e = _load(extra)
            assert _nums(cell) == pytest.approx([e["success"], e["collision"]], abs=TOL)
