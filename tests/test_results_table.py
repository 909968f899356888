"""The headline results table is generated: the committed one must be what `benchmarks/results_table.py` writes
from the committed results files, and a changed results file must change it (no training, no network)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "results_table.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)


def test_committed_table_is_what_the_results_files_give():
    proc = run("--check")
    assert proc.returncode == 0, proc.stderr


def test_editing_a_results_file_changes_the_table(tmp_path: Path):
    results = tmp_path / "results"
    shutil.copytree(ROOT / "benchmarks" / "results", results, ignore=shutil.ignore_patterns("*.png", "*.md"))
    docs = {name: tmp_path / name for name in ("BENCHMARKS.md", "README.md")}
    for name, path in docs.items():
        shutil.copy(ROOT / name, path)
    runs_page = tmp_path / "docs" / "benchmarks" / "kitchen_ant.md"
    runs_page.parent.mkdir(parents=True)
    shutil.copy(ROOT / "docs" / "benchmarks" / "kitchen_ant.md", runs_page)
    paths = ["--results-dir", str(results), "--benchmarks-md", str(docs["BENCHMARKS.md"]),
             "--readme", str(docs["README.md"]), "--docs-root", str(tmp_path)]
    assert run("--check", *paths).returncode == 0

    kitchen = results / "kitchen_state.json"
    data = json.loads(kitchen.read_text())
    data["summary"]["quest"]["goals"] = 3.21
    kitchen.write_text(json.dumps(data))
    stale = run("--check", *paths)
    assert stale.returncode != 0 and str(docs["BENCHMARKS.md"]) in stale.stderr

    before = docs["BENCHMARKS.md"].read_text()
    assert run(*paths).returncode == 0
    after = docs["BENCHMARKS.md"].read_text()
    assert "| 3.21 |" in after and "| 3.21 |" not in before
    start, end = "<!-- results-table:start -->", "<!-- results-table:end -->"
    assert before[:before.index(start)] == after[:after.index(start)]  # outside the markers: untouched
    assert before[before.index(end):] == after[after.index(end):]
    assert run("--check", *paths).returncode == 0

    # A new ablation's results file is a new row of the topic page's table of every run.
    shutil.copy(results / "kitchen_state_quest_replan8.json", results / "kitchen_state_quest_replan8_again.json")
    stale = run("--check", *paths)
    assert stale.returncode != 0 and str(runs_page) in stale.stderr and str(docs["README.md"]) not in stale.stderr
    assert run(*paths).returncode == 0
    assert "| quest_replan8 | `kitchen_state_quest_replan8_again.json` |" in runs_page.read_text()


def test_a_missing_marker_is_refused_naming_the_file(tmp_path: Path):
    readme = tmp_path / "README.md"
    readme.write_text("# no table here\n")
    proc = run("--check", "--readme", str(readme))
    assert proc.returncode != 0 and str(readme) in proc.stderr


def test_a_transfer_file_read_without_the_papers_fine_tuning_epochs_is_refused_naming_it():
    sys.path.insert(0, str(SCRIPT.parent))
    import results_table

    name = "libero_spatial_transfer.json"
    files = [{"file": name, **json.loads((SCRIPT.parent / "results" / name).read_text())}]
    read = results_table.task_success(50, 120, "what was recorded")
    with pytest.raises(ValueError, match=f"{name}.*paper_finetune_epochs"):
        read(files)


def test_a_lerobot_peer_of_a_further_file_counts_and_a_further_file_at_another_budget_is_refused():
    """A LeRobot peer trained in a call of its own (its own results file) competes for the best-peer cell and is
    named in the note; a file measured at another budget than the row's first cannot stand beside it."""
    sys.path.insert(0, str(SCRIPT.parent))
    import results_table

    def loaded(name: str) -> dict:
        return {"file": name, **json.loads((SCRIPT.parent / "results" / name).read_text())}

    first, diffusion = loaded("kitchen_state.json"), loaded("kitchen_state_diffusion_seed0.json")
    read = results_table.multigoal("tasks", 1000, "566", "what was recorded")
    assert "Not run yet: diffusion" in read([first]).note
    both = read([first, diffusion])
    assert "Not run yet" not in both.note and "diffusion: `kitchen_state_diffusion_seed0.json`" in both.note
    assert both.peer.startswith("act ") and "LeRobot's peers: diffusion 0.68, act 0.98" in both.note
    diffusion["summary"]["diffusion"]["goals"] = 3.5
    assert read([first, diffusion]).peer == "diffusion 3.50"
    diffusion["meta"]["epochs"] = 30
    with pytest.raises(ValueError, match="kitchen_state_diffusion_seed0.json was measured at another budget than "
                                         "kitchen_state.json: epochs 30 \\(not 10\\)"):
        read([first, diffusion])
