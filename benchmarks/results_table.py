"""The headline results table, generated from `benchmarks/results/*.json` so that no figure is copied by hand.

Writes the table between the marker lines `<!-- results-table:start -->` and `<!-- results-table:end -->` of
BENCHMARKS.md and README.md (everything outside them is left byte for byte). `--check` writes nothing and fails,
naming the file, when a committed table differs from what the results files give: CI runs it, so a new results
file or an edited one cannot leave an old figure in the docs.

    .venv/bin/python benchmarks/results_table.py            # rewrite both tables
    .venv/bin/python benchmarks/results_table.py --check    # exit 1 if either is stale

It also writes the topic pages' tables of every run of a spec (RUN_TABLES: each Kitchen and Ant results file,
ablations included, between `<!-- runs-table:<spec>:start/end -->`), so that no ablation's figure is copied either.

Each row names its source files and how a cell is read from them (ROWS, below). Where several files measure the
same thing, the row takes the one the write-up calls the headline and its footnote names the other runs. The
paper column is the papers' own tables (QueST: Mete et al. 2024; VQ-BeT: Lee et al. 2024), not a results file.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ("quest", "quest_offset (+ offset head)", "quest_vqbet", "LeRobot's best peer", "paper",
           "budget vs the paper's", "seeds × episodes", "checkout")
NONE = "–"


def markers(name: str) -> tuple[str, str]:
    """The marker lines a generated table sits between."""
    return f"<!-- {name}:start -->", f"<!-- {name}:end -->"


START, END = markers("results-table")


@dataclass(frozen=True)
class Cells:
    """One row's measured cells and the footnote that says which run each one is."""

    quest: str = NONE
    quest_offset: str = NONE
    quest_vqbet: str = NONE
    peer: str = NONE
    budget: str = NONE
    seeds: str = NONE
    note: str = ""


@dataclass(frozen=True)
class Row:
    label: str  # Markdown, linking the write-up (paths from the repository root: README.md and BENCHMARKS.md sit there)
    files: tuple[str, ...]  # under the results dir
    read: Callable[[list[dict]], Cells]  # the loaded files (each with its name under "file"), in `files` order
    paper: str = NONE


def pm(values: list[float], digits: int = 1) -> str:
    """Mean ± sample std (the benchmark scripts' convention), the mean alone for one value."""
    mean = statistics.mean(values)
    if len(values) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def seeds_cell(agg: dict, key: str, digits: int) -> str:
    """A benchmarks/suite.py aggregate's mean of `key`, ± its std over seeds where there are several."""
    std = agg[f"{key}_std"]
    return f"{agg[key]:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")


def overall(success: dict[str, float]) -> float:
    """A MetaWorld evaluation's overall success: the mean over its tasks (each evaluated on the same episodes)."""
    return statistics.mean(success.values())


def multitask(run_group: dict) -> list[float]:
    """A combined MetaWorld run's multitask success, one value per pretraining seed (its last checkpoint)."""
    return [overall(run["multitask"]) for run in run_group["runs"]]


def fewshot(run_group: dict, variant: str = "fewshot") -> list[float]:
    """A combined MetaWorld run's 5-shot success, one value per few-shot seed of every pretraining seed."""
    return [overall(seed["success"]) for run in run_group["runs"] for seed in run["fewshot"].get(variant, [])]


def ml45_multitask(files: list[dict]) -> Cells:
    combined, second_quest = files
    runs, meta = combined["results"], combined["meta"]
    offset = multitask(runs["quest_offset (3 + 6 epochs)"])
    longer = multitask(runs["quest_offset (3 + 9 epochs)"])
    return Cells(
        quest=pm(multitask(runs["quest (3 + 6 epochs)"])),
        quest_offset=pm(offset),
        quest_vqbet=pm(multitask(runs["quest_vqbet (3 + 6 epochs)"])),
        peer=f"diffusion {pm(multitask(runs['diffusion (3 epochs)']))} (3 epochs)",
        budget=f"{meta['demos']} of 100 demos a task, {meta['tokenizer_epochs'] + meta['prior_epochs']} of 200 epochs",
        seeds=f"1 pretraining (quest_offset {len(offset)}) × {len(meta['tasks'])} tasks × {meta['episodes']}",
        note=f"`metaworld_ml45_large_combined.json`, every peer at 3 + 6 epochs; quest_offset is the mean over "
             f"pretraining seeds {', '.join(f'{v:.1f}' for v in offset)} (seed 0 alone: "
             f"`metaworld_ml45_large_quest_offset.json`), and reaches {pm(longer)} with 3 more prior epochs "
             f"(`metaworld_ml45_large12_quest_offset.json`). A second pretraining of plain quest "
             f"(`metaworld_ml45_large_quest_no_decoder.json`, not in the combined file) gives "
             f"{overall(second_quest['results']['quest']['multitask']):.1f}. The paper trains on 100 demos a task "
             f"from the camera (this row: the 39-d state); its 200 epochs (100 a stage) are the authors' configs', the "
             f"paper states none.")


def ml45_fewshot(files: list[dict]) -> Cells:
    combined, second_quest, offset_seed0 = files
    runs, meta = combined["results"], combined["meta"]
    offset = fewshot(runs["quest_offset (3 + 6 epochs)"])
    quest = fewshot(runs["quest (3 + 6 epochs)"])
    second = [overall(seed["success"]) for seed in second_quest["results"]["quest"]["fewshot"]["fewshot"]]
    seed0 = [overall(seed["success"]) for seed in offset_seed0["results"]["quest_offset"]["fewshot"]["fewshot"]]
    return Cells(
        quest=pm(quest),
        quest_offset=pm(offset),
        quest_vqbet=pm(fewshot(runs["quest_vqbet (3 + 6 epochs)"])),
        peer=f"diffusion {pm(fewshot(runs['diffusion (3 epochs)']))} (3 epochs)",
        budget=f"{meta['finetune_epochs']} of 100 fine-tuning epochs",
        seeds=f"{len(quest)} seeds (quest_offset {len(offset)} runs) × {len(meta['held_out'])} tasks × "
              f"{meta['shot_episodes']}",
        note=f"`metaworld_ml45_large_combined.json`, the last checkpoint of the 9-epoch pretraining's fine-tuning (the "
             f"paper reports the best of 10 and fine-tunes 100 epochs, App. E.1). quest: "
             f"the 2026-12-16 pretraining; a second pretraining of the same command "
             f"(`metaworld_ml45_large_quest_no_decoder.json`) gives {pm(second)}. quest_offset: {len(offset)} runs "
             f"over two pretraining seeds; pretraining seed 0's {len(seed0)} alone give {pm(seed0)} "
             f"(`metaworld_ml45_large_quest_offset_fewshot.json`).")


def pusht_state(files: list[dict]) -> Cells:
    medium, offset0, offset1 = files
    runs, meta = medium["results"]["state"], medium["meta"]
    coverage = {peer: run["metrics"]["final_coverage"] for peer, run in runs.items()}
    offset = [f["results"]["state"]["quest_offset"]["metrics"]["final_coverage"] for f in (offset0, offset1)]
    best = max(("diffusion", "act"), key=coverage.__getitem__)
    epochs = meta["tokenizer_epochs"] + meta["prior_epochs"]
    return Cells(
        quest=f"{coverage['quest']:.3f}",
        quest_offset=f"{statistics.mean(offset):.3f} ({', '.join(f'{v:.3f}' for v in offset)})",
        quest_vqbet=f"{coverage['quest_vqbet']:.3f}",
        peer=f"{best} {coverage[best]:.3f}",
        budget=f"{epochs} of 2,000 epochs, {meta['demos']} of 206 demos",
        seeds=f"1 training seed (quest_offset 2) × {meta['episodes']}",
        note="Final coverage at 35 epochs, `pusht_medium.json` (quest: `quest_pusht.yaml` without the offset head, "
             "as at 30f0be5) and `pusht_medium_quest_offset{,_seed1}.json` (training seeds 0 and 1; the head has "
             "been the preset's default since). LeRobot's peers: diffusion and act.")


def pusht_image(files: list[dict]) -> Cells:
    (combined,) = files
    runs, meta = combined["results"]["image"], combined["meta"]

    def cell(peer: str) -> str:
        return f"{runs[peer]['metrics']['final_coverage']:.3f} ({runs[peer]['epochs']} epochs)"

    best = max(("act", "diffusion", "vqbet"), key=lambda peer: runs[peer]["metrics"]["final_coverage"])
    own = runs["quest"]["own_runs"]
    return Cells(
        quest_offset=cell("quest"),
        quest_vqbet=cell("quest_vqbet"),
        peer=f"{best} {cell(best)}",
        budget=f"{runs['quest']['epochs']} of 2,000 epochs, {meta['demos']} of 206 demos",
        seeds=f"1 × {meta['episodes']}",
        note="`pusht_medium_image.json` (96x96 camera + agent position): quest is `quest_pusht.yaml`, whose offset "
             "head is on, hence the quest_offset column. LeRobot's and quest_vqbet's image runs are capped by the "
             "CPU; at their budgets quest's own shorter runs give "
             + ", ".join(f"{run['metrics']['final_coverage']:.3f} ({run['epochs']} epochs)" for run in own.values())
             + ".")


def metaworld_camera(files: list[dict]) -> Cells:
    medium, quick_quest, quick_offset = files
    meta, quick_meta = medium["meta"], quick_offset["meta"]
    quick = {name: overall(f["results"][name]["multitask"])
             for name, f in (("quest", quick_quest), ("quest_offset", quick_offset))}
    return Cells(
        quest=f"{overall(medium['results']['quest']['multitask']):.0f}",
        budget=f"{meta['demos']} of 100 demos a task, {meta['tokenizer_epochs'] + meta['prior_epochs']} of 200 "
               f"epochs, {len(meta['tasks'])} of 45 tasks",
        seeds=f"1 × {len(meta['tasks'])} tasks × {meta['episodes']}",
        note=f"`metaworld_ml45_medium_pixels_robot_state_quest.json`: the medium mode, the QueST authors' "
             f"observation (128x128 corner2 camera + hand and gripper, no object state). quest_offset ran from the "
             f"camera in the quick mode only ({quick_meta['demos']} demos, "
             f"{quick_meta['tokenizer_epochs'] + quick_meta['prior_epochs']} epochs: {quick['quest_offset']:.0f} "
             f"against quest's {quick['quest']:.0f}, `metaworld_ml45_pixels_robot_state_quest{{,_offset}}.json`). "
             f"The paper column is its QueST rows of these 5 tasks after 45-task training.")


def speed(files: list[dict], field: str, digits: int, note: str) -> Cells:
    (data,) = files
    rows = {row["policy"]: row for row in data["rows"] if row["setting"] == "image"}

    def value(policy: str) -> float:
        row = rows[policy]
        return row[field] if field in row else row["latency"][field]

    def ms(policy: str) -> str:
        return f"{value(policy):.{digits}f} ms"

    best = min(("vqbet", "diffusion"), key=value)
    return Cells(
        quest=ms("quest"),
        quest_vqbet=ms("quest_vqbet"),
        peer=f"{best} {ms(best)}",
        seeds=(f"{data['meta']['train_timed_steps']} timed steps" if field == "stage2_ms"
               else f"{rows['quest']['latency']['calls']} calls"),
        note=note)


def training_step(files: list[dict]) -> Cells:
    return speed(files, "stage2_ms", 0,
                 "`speed.json`, image 96x96 + state, synthetic batches, each policy at its default (paper) sizes, "
                 "2 threads on an idle machine, the optimizer step included; quest with the paper's decoder (the "
                 "block-causal option and the CPU preset: [speed.md](docs/benchmarks/speed.md)). No offset-head row.")


def replanning(files: list[dict]) -> Cells:
    latency = {row["policy"]: row["latency"] for row in files[0]["rows"] if row["setting"] == "image"}
    counts = ", ".join(f"{policy} {latency[policy]['replans']} of {latency[policy]['calls']}"
                       for policy in ("quest", "quest_vqbet", "vqbet"))
    return speed(files, "replan_mean_ms", 1,
                 f"`speed.json`, as row 7: the mean of the calls that found the action queue empty and planned a "
                 f"new chunk ({counts}).")


def quickstart(files: list[dict]) -> Cells:
    (data,) = files
    result, settings = data["result"], data["meta"]["settings"]
    epochs = int(settings["STEPS"]) * 32 / result["frames"]  # the script trains at batch 32
    stages = ", ".join(f"{stage} {seconds / 60:.1f}" for stage, seconds in result["stage_s"].items())
    return Cells(
        quest=f"{result['overall_pc']:.1f}",
        budget=f"{epochs:.0f} epochs, {settings['EPISODES']} demos a task, {len(result['success_pc'])} tasks",
        seeds=f"1 × {len(result['success_pc'])} tasks × {settings['EVAL_EPISODES']}",
        note=f"`quickstart.json` (`benchmarks/quickstart.py`): `scripts/quickstart.sh` as shipped, three easy "
             f"MetaWorld tasks of ours (no paper reports them), "
             + ", ".join(f"{task} {rate:.0f} %" for task, rate in result["success_pc"].items())
             + f"; {result['wall_s'] / 60:.1f} min on {data['meta']['nproc']} cores, the venv set up (minutes: "
               f"{stages}), peak memory {result['peak_rss_gb']:.2f} GB.")


# The meta fields of a benchmarks/suite.py results file that make its budget (a row's files must agree on them), with
# the value of a file older than the field.
BUDGET = {"demos": None, "epochs": None, "tokenizer_epochs": None, "batch_size": None, "episodes": None, "shots": 0,
          "finetune_epochs": 0}


@dataclass(frozen=True)
class SuiteColumns:
    """What a benchmarks/suite.py row shows of its results file (and of its further files' ablations)."""

    file: str  # the row's first file, whose peers the columns show
    meta: dict
    summary: dict  # peer -> its aggregate over seeds
    found: dict[str, tuple[dict, dict]]  # the further files' peers and ablations -> (their file, their aggregate)
    shown: Callable[[dict], str]  # an aggregate's cell
    cells: dict[str, str]  # our columns
    lerobot: dict[str, dict]  # LeRobot's peers measured, in the first file or a further one -> their aggregate
    best: str | None  # LeRobot's best peer by the headline number (None: none was run)
    missing: list[str]  # the peers measured nowhere
    stood_in: dict[str, dict]  # the stand-ins used: ablation -> aggregate
    note: str  # the footnote's sentence saying where the stand-ins come from ("": none used)


def suite_columns(files: list[dict], key: str, digits: int,
                  stand_ins: dict[str, tuple[str, str]]) -> SuiteColumns:
    """A row's columns of ours from its first file's `summary` (`key` its headline number, shown to `digits`), a
    column it lacks from the ablation `stand_ins` names (column -> (ablation, what it changes)) where one of the
    row's further files has it; LeRobot's peers from the first file, else from a further one (a peer trained in a
    call of its own). Every file must have been measured at the first's budget."""
    data, *ablations = files
    summary = data["summary"]
    for other in ablations:
        theirs, ours = ({field: f["meta"].get(field, older) for field, older in BUDGET.items()} for f in (other, data))
        differ = [f"{field} {theirs[field]!r} (not {ours[field]!r})" for field in BUDGET if theirs[field] != ours[field]]
        if differ:
            raise ValueError(f"{other['file']} was measured at another budget than {data['file']}: "
                             + "; ".join(differ))
    found = {peer: (f, runs) for f in ablations for peer, runs in f["summary"].items()}
    used = {column: ablation for column, (ablation, _) in stand_ins.items()
            if column not in summary and ablation in found}

    def shown(agg: dict) -> str:
        return seeds_cell(agg, key, digits)

    def cell(column: str) -> str:
        if column in summary:
            return shown(summary[column])
        if column in used:
            change = stand_ins[column][1]
            return shown(found[used[column]][1]) + (f" ({change})" if change else "")
        return NONE

    lerobot = {peer: summary[peer] if peer in summary else found[peer][1] for peer in ("diffusion", "act")
               if peer in summary or peer in found}
    sources = [f"{column}: `{found[ablation][0]['file']}`, the `{ablation}` ablation"
               for column, ablation in used.items()]
    sources += [f"{peer}: `{found[peer][0]['file']}`" for peer in lerobot if peer not in summary]
    return SuiteColumns(
        file=data["file"], meta=data["meta"], summary=summary, found=found, shown=shown,
        cells={column: cell(column) for column in ("quest", "quest_offset", "quest_vqbet")}, lerobot=lerobot,
        best=max(lerobot, key=lambda peer: lerobot[peer][key], default=None),
        missing=[peer for peer in ("quest", "quest_vqbet", "diffusion", "act")
                 if peer not in {*summary, *used, *lerobot}],
        stood_in={ablation: found[ablation][1] for ablation in used.values()},
        note=f" {'; '.join(sources)}, at the same budget and evaluation episodes." if sources else "")


def multigoal(unit: str, paper_epochs: int, paper_demos: str | None, what: str,
              stand_ins: dict[str, tuple[str, str]] | None = None,
              mentions: dict[str, str] | None = None) -> Callable[[list[dict]], Cells]:
    """A benchmarks/suite.py results file (Kitchen, Ant): the `unit` (tasks, goals) completed of 4 at the last
    checkpoint, the mean over the seeds trained; `what` says what was recorded and observed (`paper_demos`: None
    where the paper does not say how many). `stand_ins`: column -> (an ablation, what it changes) for a column
    whose peer the first file lacks (quest_offset: an ablation of quest; a peer too slow to run as preset), read
    from the row's further files (that ablation's own results, at the same budget). `mentions`: ablations (-> what
    they change) whose results the footnote gives beside the presets', read from those files too."""
    stand_ins, mentions = stand_ins or {}, mentions or {}

    def read(files: list[dict]) -> Cells:
        row = suite_columns(files, "goals", 2, stand_ins)
        meta = row.meta
        mentioned = [f"`{ablation}` ({change}) {row.shown(row.found[ablation][1])}"
                     for ablation, change in mentions.items() if ablation in row.found]
        return Cells(
            **row.cells, peer=f"{row.best} {row.lerobot[row.best]['goals']:.2f}" if row.best else NONE,
            budget=f"{meta['epochs']} of {paper_epochs:,} epochs, {meta['demos']}"
                   + (f" of {paper_demos} demos" if paper_demos else " demos"),
            seeds=f"{len(meta['trained_seeds'])} × {meta['episodes']}",
            note=f"`{row.file}`: expected {unit} completed of 4, {what}; mean ± std over the seeds a file "
                 "trained (the seeds column: the presets')."
                 + row.note
                 + (f" LeRobot's peers: {', '.join(f'{peer} {row.shown(agg)}' for peer, agg in row.lerobot.items())}."
                    if len(row.lerobot) > 1 else "")
                 + (f" Ablations at the same budget ([every run](docs/benchmarks/kitchen_ant.md#every-run)): "
                    f"{', '.join(mentioned)}." if mentioned else "")
                 + (f" Not run yet: {', '.join(row.missing)}." if row.missing else ""))
    return read


def task_success(paper_demos: int, paper_epochs: int, what: str,
                 stand_ins: dict[str, tuple[str, str]] | None = None,
                 paper_finetune_epochs: int | None = None) -> Callable[[list[dict]], Cells]:
    """A benchmarks/suite.py results file of TaskSuccess (LIBERO): the success rate, the mean over its evaluated
    tasks, at the last checkpoint, mean ± std over the seeds trained; `what` says what was recorded and observed,
    `stand_ins` as `multigoal`'s. A transfer's file (its budget has shots) gives its fine-tuning budget against the
    paper's `paper_finetune_epochs` before its pretraining's."""
    stand_ins = stand_ins or {}

    def read(files: list[dict]) -> Cells:
        row = suite_columns(files, "success", 1, stand_ins)
        meta = row.meta
        per_task = "; ".join(f"{peer} " + ", ".join(f"{task} {rate:.0f}" for task, rate in agg["per_task"].items())
                             for peer, agg in {**row.summary, **row.stood_in}.items())
        trained, evaluated = len(meta["recipe"]["task_ids"]), len(next(iter(row.summary.values()))["per_task"])
        budget = f"{meta['demos']} of {paper_demos} demos a task, {meta['epochs']} of {paper_epochs} epochs, " \
                 f"{trained} tasks"
        if meta.get("shots"):
            if paper_finetune_epochs is None:
                raise ValueError(f"{row.file} is a transfer's results file: its row needs paper_finetune_epochs")
            budget = (f"{meta['shots']} shots a task, {meta['finetune_epochs']} of {paper_finetune_epochs} fine-tuning "
                      f"epochs, {evaluated} tasks; pretrained on {budget}")
        return Cells(
            **row.cells, peer=f"{row.best} {row.shown(row.lerobot[row.best])}" if row.best else NONE, budget=budget,
            seeds=f"{len(meta['trained_seeds'])} × {evaluated} tasks × {meta['episodes']}",
            note=f"`{row.file}`: success % (the env's own), the mean over {evaluated} tasks, {what}; per "
                 f"task: {per_task}." + row.note + (f" Not run yet: {', '.join(row.missing)}." if row.missing else ""))
    return read


# The rows, in order: (label, source files, how a cell is read, the paper's number).
ROWS = (
    Row("[ML45 multitask, 45 tasks, state](docs/benchmarks/metaworld.md) (%)",
        ("metaworld_ml45_large_combined.json", "metaworld_ml45_large_quest_no_decoder.json"), ml45_multitask,
        "91.7 (QueST, Table 11)"),
    Row("[ML45 5-shot, the authors' 5 held-out tasks](docs/benchmarks/metaworld.md) (%)",
        ("metaworld_ml45_large_combined.json", "metaworld_ml45_large_quest_no_decoder.json",
         "metaworld_ml45_large_quest_offset_fewshot.json"), ml45_fewshot, "71.9 (QueST, Table 9)"),
    Row("[PushT, state](docs/benchmarks/pusht.md) (final coverage)",
        ("pusht_medium.json", "pusht_medium_quest_offset.json", "pusht_medium_quest_offset_seed1.json"), pusht_state,
        "0.78 (VQ-BeT, Table 2)"),
    Row("[PushT, image](docs/benchmarks/pusht_image.md) (final coverage)", ("pusht_medium_image.json",), pusht_image,
        "0.68 (VQ-BeT, Table 2)"),
    Row("[MetaWorld from the camera, 5 tasks](docs/benchmarks/metaworld_camera.md) (%)",
        ("metaworld_ml45_medium_pixels_robot_state_quest.json", "metaworld_ml45_pixels_robot_state_quest.json",
         "metaworld_ml45_pixels_robot_state_quest_offset.json"), metaworld_camera, "86.0 (QueST, Table 11)"),
    Row("[Quickstart](docs/benchmarks/quickstart.md) (%)", ("quickstart.json",), quickstart),
    Row("[Training step, stage 2, batch 64](docs/benchmarks/speed.md)", ("speed.json",), training_step),
    Row("[Replanning `select_action`, batch 1](docs/benchmarks/speed.md)", ("speed.json",), replanning),
    Row("[Kitchen, state](docs/benchmarks/kitchen_ant.md) (tasks of 4)",
        ("kitchen_state.json", "kitchen_state_quest_offset.json", "kitchen_state_quest_vqbet_lr10x.json",
         "kitchen_state_quest_offset_replan16.json", "kitchen_state_diffusion_seed0.json"),
        multigoal("tasks", 1000, "566", "our expert's demonstrations (the paper: 566 human ones), the 30 joint "
                  "positions split robot / objects", {"quest_offset": ("quest_offset", "")},
                  {"quest_vqbet_lr10x": "the prior's learning rate 10x the paper's",
                   "quest_offset_replan16": "replanning after 16 actions, not 4"}),
        "3.66 (VQ-BeT, Table 2)"),
    Row("[Multimodal Ant](docs/benchmarks/kitchen_ant.md) (goals of 4)",
        ("ant.json", "ant_quest_vqbet_obs10.json", "ant_quest_offset.json", "ant_quest_vqbet_obs10_lr10x.json"),
        multigoal("goals", 300, None, "our model-predictive expert's demonstrations (the paper does not say how many "
                  "it trained on), the 29-d state",
                  {"quest_vqbet": ("quest_vqbet_obs10", "10 frames, not 100"), "quest_offset": ("quest_offset", "")},
                  {"quest_vqbet_obs10_lr10x": "10 frames and the prior's learning rate 10x the paper's"}),
        "3.22 (VQ-BeT, Table 2)"),
    Row("[LIBERO-spatial multitask, cameras](docs/benchmarks/libero.md) (%)",
        ("libero_spatial.json", "libero_spatial_quest_offset.json"),
        task_success(50, 120, "our expert's demonstrations on sampled layouts (the paper: LIBERO's human ones), "
                     "both 128x128 cameras + the 8-d state, evaluated on LIBERO's shipped init states",
                     {"quest_offset": ("quest_offset", "")}),
        "89.5 (QueST, Table 10, LIBERO-90)"),
    Row("[LIBERO-spatial 5-shot, 2 held-out tasks, cameras]"
        "(docs/benchmarks/libero.md#transfer-pretrained-on-8-tasks-5-shot-on-the-other-2) (%)",
        ("libero_spatial_transfer.json", "libero_spatial_transfer_quest_offset.json"),
        task_success(50, 120, "pretrained on our expert's demonstrations of tasks 0-7 on sampled layouts, fine-tuned "
                     "on 5 of each held-out task recorded for the seed, both 128x128 cameras + the 8-d state, "
                     "evaluated on LIBERO's shipped init states", {"quest_offset": ("quest_offset", "")},
                     paper_finetune_epochs=100),
        "67.3 (QueST, Table 8, LIBERO-LONG)"),
)


def checkout(files: list[dict]) -> str:
    """The code versions the row's files record (`meta.code`, written since 2026-12-22; older files have none)."""
    codes = sorted({f["meta"]["code"] for f in files if f["meta"].get("code")})
    return ", ".join(f"`{code}`" for code in codes) or NONE


def table(results_dir: Path) -> str:
    """The Markdown between the markers: the table, then one footnote per row saying which run each cell is."""
    lines = ["| | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    notes = []
    for number, row in enumerate(ROWS, start=1):
        files = [{"file": name, **json.loads((results_dir / name).read_text())} for name in row.files]
        cells = row.read(files)
        values = (cells.quest, cells.quest_offset, cells.quest_vqbet, cells.peer, row.paper, cells.budget,
                  cells.seeds, checkout(files))
        lines.append(f"| {row.label} [{number}] | " + " | ".join(values) + " |")
        notes.append(f"{number}. {cells.note}")
    return "\n".join([*lines, "", *notes, "",
                      "Generated by `benchmarks/results_table.py` from `benchmarks/results/*.json`; \"–\": not "
                      "measured. Paper numbers: QueST (Mete et al., 2024) Tables 8, 9, 10 and 11, the means of their "
                      "QueST columns; VQ-BeT (Lee et al., 2024) Table 2, unconditional; budgets against VQ-BeT's Table 13 "
                      "epochs and the papers' demonstration counts. Checkout: the results file's `meta.code` "
                      "(`git describe` of the benchmark's checkout), recorded since 2026-12-22; older files have "
                      "none."]) + "\n"


# Topic pages' tables of every run of a benchmarks/suite.py spec, ablations included: page -> the specs' stems.
RUN_TABLES = {Path("docs/benchmarks/kitchen_ant.md"): ("kitchen_state", "ant")}


def runs_table(results_dir: Path, stem: str) -> str:
    """Every run of a suite spec (`<stem>.json`, then its ablations' `<stem>_<ablation>.json`): the tasks or goals
    completed at each evaluated epoch, the mean over the seeds trained."""
    files = [results_dir / f"{stem}.json", *sorted(results_dir.glob(f"{stem}_*.json"))]
    loaded = [(path.name, json.loads(path.read_text())) for path in files]
    runs = [(name, data["meta"], peer, seeds) for name, data in loaded for peer, seeds in data["results"].items()]
    epochs = sorted({float(e) for *_, seeds in runs for run in seeds.values() for e in run["curve"]})
    lines = ["| run | results file | demos, epochs | seeds | " + " | ".join(f"{e:g} epochs" for e in epochs)
             + " | p1 (last) | train min (mean) |", "|---" * (len(epochs) + 6) + "|"]
    for name, meta, peer, seeds in runs:
        def at(epoch: float) -> str:
            values = [run["curve"][key]["goals"] for run in seeds.values() for key in run["curve"]
                      if float(key) == epoch]
            return f"{statistics.mean(values):.2f}" if values else NONE
        p1 = statistics.mean(run["metrics"]["p"][0] for run in seeds.values())
        minutes = statistics.mean(run["train"]["wall_s"] for run in seeds.values()) / 60
        lines.append(f"| {peer} | `{name}` | {meta['demos']}, {meta['epochs']} | {', '.join(seeds)} | "
                     + " | ".join(at(e) for e in epochs)
                     + f" | {p1:.2f} | {minutes:.0f} |")
    return "\n".join(lines) + "\n"


def replaced(path: Path, text: str, generated: str, start_marker: str = START, end_marker: str = END) -> str:
    """`text` with what lies between the markers replaced by `generated`; refused, naming the file, without them."""
    start, end = text.find(start_marker + "\n"), text.find(end_marker)
    if start < 0 or end < 0 or end < start:
        raise SystemExit(f"{path}: needs the marker lines {start_marker} and {end_marker} (in that order) around "
                         "its generated table")
    return text[:start + len(start_marker) + 1] + generated + text[end:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a committed table is stale")
    parser.add_argument("--results-dir", type=Path, default=ROOT / "benchmarks" / "results")
    parser.add_argument("--benchmarks-md", type=Path, default=ROOT / "BENCHMARKS.md")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--docs-root", type=Path, default=ROOT, help="where the topic pages' paths start")
    args = parser.parse_args()
    generated = table(args.results_dir)
    pages = {args.benchmarks_md: [(generated, START, END)], args.readme: [(generated, START, END)]}
    for page, stems in RUN_TABLES.items():
        pages[args.docs_root / page] = [(runs_table(args.results_dir, stem), *markers(f"runs-table:{stem}"))
                                        for stem in stems]
    stale = []
    for path, tables in pages.items():
        text = path.read_text()
        new = text
        for table_text, start, end in tables:
            new = replaced(path, new, table_text, start, end)
        if new == text:
            continue
        if args.check:
            stale.append(path)
        else:
            path.write_text(new)
            print(f"wrote the generated tables into {path}")
    if stale:
        sys.exit("results table out of date in " + ", ".join(map(str, stale))
                 + ": run `python benchmarks/results_table.py`")


if __name__ == "__main__":
    main()
