"""The smallest smoke of each benchmark script, so the scripts keep working (their numbers are not tested)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tests.conftest import TINY_QUEST, assert_same_training_state

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.slow
def test_speed_benchmark_smoke(tmp_path):
    subprocess.run([sys.executable, str(BENCHMARKS / "speed.py"), "--policies", "quest", "quest_cpu",
                    "quest_cpu_offset", "--settings", "state", "--warmup", "0", "--steps", "1", "--calls", "9",
                    "--results-dir", str(tmp_path)],
                   check=True, capture_output=True, timeout=600)
    rows = {row["policy"]: row for row in json.loads((tmp_path / "speed.json").read_text())["rows"]}
    assert len(rows) == 3 and (tmp_path / "speed.md").is_file()
    assert rows["quest_cpu_offset"]["params_m"] > rows["quest_cpu"]["params_m"]  # the offset head


def _run(script: str, tmp_path: Path, *args: str) -> dict:
    subprocess.run([sys.executable, str(BENCHMARKS / script), *args, "--results-dir", str(tmp_path)],
                   check=True, capture_output=True, timeout=900)
    name = Path(script).stem
    assert (tmp_path / f"{name}.md").is_file() and (tmp_path / f"{name}.png").is_file()
    return json.loads((tmp_path / f"{name}.json").read_text())


@pytest.mark.slow
def test_metaworld_benchmark_smoke(tmp_path):
    args = ["--peers", "quest", "--tasks", "reach-v3", "--held-out", "door-lock-v3", "--demos", "1", "--shots", "1",
            "--tokenizer-epochs", "1", "--prior-epochs", "2", "--curve-every", "1", "--batch-size", "64",
            "--episodes", "1", "--episode-length", "5", "--finetune-epochs", "2", "--finetune-curve-every", "1",
            "--seeds", "2", "--finetune-variants", "task_only", "--work-dir", str(tmp_path / "work")]
    results = _run("metaworld_ml45.py", tmp_path, *args)["results"]["quest"]
    assert set(results["multitask"]) == {"reach-v3"}
    # The checkpoint at the end of the tokenizer stage (epoch 1) is skipped, epochs 2 and 3 are evaluated.
    assert list(results["curve"]) == ["2.0", "3.0"]
    # QueST is also evaluated replanning after half its chunk (an ablation row), multitask and few-shot.
    assert set(results["variants"]["replan_2"]) == {"reach-v3"}
    fewshot = results["fewshot"]
    assert set(fewshot) == {"fewshot", "replan_2", "task_only"} and all(len(r) == 2 for r in fewshot.values())
    # Each seed fine-tunes on its own demonstrations with its own seed, evaluated at both checkpoints.
    first, second = fewshot["fewshot"]
    assert set(first["success"]) == {"door-lock-v3"} and list(first["curve"]) == ["1.0", "2.0"]
    commands = [json.loads((tmp_path / "work" / f"quest_fewshot_seed{s}.result.json").read_text())["command"]
                for s in (0, 1)]
    assert "--seed=0" in commands[0] and "--seed=1" in commands[1]
    assert any("mw_shots_seed1" in arg for arg in commands[1]) and "--policy.decoder_l1_weight=10" in commands[0]
    ablation = json.loads((tmp_path / "work" / "quest_task_only_seed0.result.json").read_text())["command"]
    assert "--policy.stage2_trains=task" in ablation
    report = (tmp_path / "metaworld_ml45.md").read_text()
    assert "2 seeds" in report and "±" in report
    assert "quest, replanning 2 times a chunk" in report and (tmp_path / "metaworld_ml45_curve.png").is_file()
    # A second call with a kept --work-dir trains and evaluates nothing again.
    evaluations = sorted((tmp_path / "work").rglob("metaworld_eval_*.json"))
    stamps = [p.stat().st_mtime_ns for p in evaluations]
    # ... also with the few-shot runs handed to two processes, which give them back in order.
    again = _run("metaworld_ml45.py", tmp_path, *args, "--jobs", "2")["results"]["quest"]
    assert again == results and [p.stat().st_mtime_ns for p in evaluations] == stamps


@pytest.mark.slow
def test_metaworld_benchmark_from_the_camera_smoke(tmp_path):
    """--obs-type pixels_robot_state records and evaluates the authors' observation; --shots 0: multitask only."""
    data = _run("metaworld_ml45.py", tmp_path, "--obs-type", "pixels_robot_state", "--image-size", "32",
                "--shots", "0", "--peers", "quest", "--tasks", "reach-v3", "--demos", "1", "--tokenizer-epochs", "1",
                "--prior-epochs", "1", "--batch-size", "64", "--episodes", "1", "--episode-length", "5",
                "--num-workers", "1", "--work-dir", str(tmp_path / "work"), "--name", "metaworld_ml45")
    assert data["meta"]["obs_type"] == "pixels_robot_state" and data["meta"]["image_size"] == 32
    # The camera frames decoded in a loader process of lerobot-train's own.
    assert "--num_workers=1" in json.loads((tmp_path / "work" / "quest_multitask.result.json").read_text())["command"]
    results = data["results"]["quest"]
    assert set(results["multitask"]) == {"reach-v3"} and results["fewshot"] == {}
    report = (tmp_path / "metaworld_ml45.md").read_text()
    assert "camera + hand/gripper of this and the previous frame" in report and "quest multitask >= 85 %" in report


@pytest.mark.slow
def test_tokenizer_benchmark_smoke(tmp_path):
    rows = _run("tokenizer_quality.py", tmp_path, "--tasks", "reach-v3", "--demos", "2", "--steps", "2")["rows"]
    assert len(rows) == 6 and all(0 < row["codebook_usage"] <= 1 for row in rows.values())


@pytest.mark.slow
def test_vqbet_comparison_smoke(tmp_path):
    """Also the check that LeRobot's vqbet and quest_vqbet train (lerobot-train) and evaluate in one environment
    on the same one-camera + state data, at their default sizes."""
    results = _run("vqbet_comparison.py", tmp_path, "--tasks", "reach-v3", "--demos", "1", "--steps", "2",
                   "--tokenizer-steps", "1", "--batch-size", "4", "--episodes", "1", "--episode-length", "5")["results"]
    assert set(results) == {"quest_vqbet", "vqbet"}
    for result in results.values():
        assert 0 < result["codebook_usage"]["layer 1"] <= 1 and result["latency"]["calls"] > 0


@pytest.mark.slow
def test_multimodal_benchmark_smoke(tmp_path):
    out = _run("multimodal.py", tmp_path, "--peers", "quest_vqbet", "--demos", "3", "--steps", "2",
               "--tokenizer-steps", "1", "--batch-size", "4", "--episodes", "2", "--episode-length", "5")
    assert out["demonstrations"]["p"] == [1.0, 1.0, 1.0, 1.0]  # the expert's kept episodes reach every corner
    assert out["results"]["quest_vqbet"]["metrics"]["episodes"] == 2


@pytest.mark.slow
def test_kitchen_benchmark_smoke(tmp_path):
    """The spec-shaped benchmark (suite.py) end to end on two recorded Kitchen episodes: every peer trains with
    lerobot-train (LeRobot's diffusion and ACT on the split state) and is evaluated; a second call reuses it all."""
    args = ["--demos", "2", "--epochs", "2", "--tokenizer-epochs", "1", "--curve-every", "1", "--batch-size", "64",
            "--episodes", "1", "--eval-length", "10", "--seeds", "1", "--num-workers", "0",
            "--work-dir", str(tmp_path / "work")]
    subprocess.run([sys.executable, str(BENCHMARKS / "kitchen.py"), *args, "--results-dir", str(tmp_path)],
                   check=True, capture_output=True, timeout=900)
    data = json.loads((tmp_path / "kitchen_state.json").read_text())
    demos = data["demonstrations"]
    assert demos["goals"] == 4 and demos["p"] == [1.0] * 4 and len(demos["orders"]) == 2
    assert all(len(order) == 4 for order in demos["orders"])  # the last task read off the final frame
    assert set(data["summary"]) == {"quest", "quest_vqbet", "diffusion", "act"}
    # The two-stage peers' first epoch trains the tokenizer: only epoch 2 is evaluated; the others at 1 and 2.
    assert list(data["results"]["quest"]["0"]["curve"]) == ["2.0"]
    assert list(data["results"]["act"]["0"]["curve"]) == ["1.0", "2.0"]
    report = (tmp_path / "kitchen_state.md").read_text()
    assert "## Targets" in report and (tmp_path / "kitchen_state_curve.png").is_file()
    # The drift diagnosis on the trained quest: open-loop error on a demonstration, a short closed-loop rollout.
    checkpoint = tmp_path / "work" / "kitchen_state_quick" / "quest_seed0" / "checkpoints" / "last" / "pretrained_model"
    subprocess.run([sys.executable, str(BENCHMARKS / "kitchen_drift.py"), "--checkpoint", str(checkpoint),
                    "--dataset", str(tmp_path / "work" / "kitchen_state_2demos"), "--episodes", "1", "--rollouts", "1",
                    "--rollout-length", "10", "--out", str(tmp_path / "drift.json")],
                   check=True, capture_output=True, timeout=600)
    drift = json.loads((tmp_path / "drift.json").read_text())
    assert 0 < drift["frames"] <= demos["steps"]["max"]  # one demonstration's frames
    assert 0 < drift["open_loop_mae"] < 2 and drift["held_out_distance"]["mean"] > 0  # actions lie in [-1, 1]
    assert list(drift["rollout_distance"]) == ["9"]
    evaluations = sorted((tmp_path / "work").rglob("kitchen_state_eval_*.json"))
    stamps = [p.stat().st_mtime_ns for p in evaluations]
    subprocess.run([sys.executable, str(BENCHMARKS / "kitchen.py"), *args, "--results-dir", str(tmp_path)],
                   check=True, capture_output=True, timeout=900)
    assert [p.stat().st_mtime_ns for p in evaluations] == stamps
    # An inference ablation evaluates quest's own checkpoints replanning after 8 actions: it trains nothing.
    subprocess.run([sys.executable, str(BENCHMARKS / "kitchen.py"), *args, "--peers", "quest_replan8",
                    "--results-dir", str(tmp_path)], check=True, capture_output=True, timeout=900)
    ablated = json.loads((tmp_path / "kitchen_state_quest_replan8.json").read_text())["results"]["quest_replan8"]["0"]
    assert list(ablated["curve"]) == ["2.0"] and ablated["train"] == data["results"]["quest"]["0"]["train"]
    assert not (tmp_path / "work" / "kitchen_state_quick" / "quest_replan8_seed0").exists()
    run = checkpoint.parents[2]  # <run>/checkpoints/last/pretrained_model: quest's run
    assert [p.name for p in run.glob("checkpoints/0*/*_quest_replan8.json")] == \
        ["kitchen_state_eval_1x10_seed1000_quest_replan8.json"]  # beside its own evaluation, not over it
    assert "quest's checkpoints evaluated with `--policy.n_action_steps=8`" in \
        (tmp_path / "kitchen_state_quest_replan8.md").read_text()


@pytest.mark.slow
def test_a_transfer_spec_pretrains_once_and_fine_tunes_each_seed_on_its_own_shots(tmp_path):
    """suite.py's transfer protocol (LIBERO's, here on Kitchen's cheap state expert): every peer is pretrained
    once with seed 0, each seed fine-tunes that checkpoint on shots recorded for it (quest with its decoder L1),
    only the fine-tuning is evaluated, and a second call reuses every run and evaluation."""
    script = (f"import dataclasses, sys; sys.path.insert(0, {str(BENCHMARKS)!r}); import kitchen, suite; "
              "spec = dataclasses.replace(kitchen.SPECS['kitchen_state'], name='kt', peers={k: kitchen.PEERS[k] "
              "for k in ('quest', 'act')}, target=None, transfer=suite.Transfer(recipe={'env': 'kitchen', "
              "'obs_type': kitchen.KITCHEN_SPLIT_STATE}, flags={'quest': ('--policy.decoder_l1_weight=10',)})); "
              "suite.main({'kt': spec}, 'transfer')")
    args = ["--demos", "2", "--epochs", "2", "--tokenizer-epochs", "1", "--batch-size", "64", "--episodes", "1",
            "--eval-length", "10", "--seeds", "2", "--shots", "1", "--finetune-epochs", "2", "--curve-every", "1",
            "--num-workers", "0", "--work-dir", str(tmp_path / "work"), "--results-dir", str(tmp_path)]
    subprocess.run([sys.executable, "-c", script, *args], check=True, capture_output=True, timeout=900)
    data = json.loads((tmp_path / "kt.json").read_text())
    work = tmp_path / "work"
    markers = {seed: json.loads((work / f"kt_1shots_seed{seed}.recorded.json").read_text())["settings"]
               for seed in (0, 1)}
    assert [markers[s]["seed"] for s in (0, 1)] == [1000, 2000] and markers[0]["episodes_per_task"] == 1
    for peer in ("quest", "act"):
        runs = data["results"][peer]
        pretrained = work / "kt_quick" / f"{peer}_pretrained"
        assert runs["0"]["pretrain"] == runs["1"]["pretrain"]  # trained once, with seed 0
        assert "--seed=0" in json.loads((work / "kt_quick" / f"{peer}_pretrained.result.json").read_text())["command"]
        for seed in ("0", "1"):
            command = json.loads((work / "kt_quick" / f"{peer}_seed{seed}.result.json").read_text())["command"]
            assert command[1] == f"--policy.path={pretrained}/checkpoints/last/pretrained_model"
            assert ("--policy.decoder_l1_weight=10" in command) == (peer == "quest")
            assert f"--dataset.root={work / f'kt_1shots_seed{seed}'}" in command and f"--seed={seed}" in command
            # The fine-tuning's curve: both its epochs (a fine-tuned quest has no tokenizer stage left).
            assert list(runs[seed]["curve"]) == ["1.0", "2.0"]
    assert not list((work / "kt_quick").glob("*_pretrained/checkpoints/*/kt_eval_*.json"))  # not evaluated
    assert "Transfer: each peer is pretrained once as above" in (tmp_path / "kt.md").read_text()
    evaluations = sorted((work / "kt_quick").rglob("kt_eval_*.json"))
    stamps = [p.stat().st_mtime_ns for p in evaluations]
    subprocess.run([sys.executable, "-c", script, *args], check=True, capture_output=True, timeout=900)
    assert [p.stat().st_mtime_ns for p in sorted((work / "kt_quick").rglob("kt_eval_*.json"))] == stamps


def test_vqbet_goal_metrics_cap_the_count_at_the_demonstrations_goals():
    """VQ-BeT's expected goals is the sum of p1..p4 (paper Tables 2 and 9: 1.00 + 0.98 + 0.91 + 0.77 = 3.66); a
    fifth kitchen task counts as the fourth."""
    sys.path.insert(0, str(BENCHMARKS))
    import kitchen
    from suite import goal_metrics

    metrics = goal_metrics([[0, 1, 2, 3], [1, 0, 2, 3, 5], [0]], [4, 5, 1], 4)
    assert metrics["p"] == [1.0, 2 / 3, 2 / 3, 2 / 3] and metrics["goals"] == pytest.approx(sum(metrics["p"]))
    assert metrics["entropy_bits"] == pytest.approx(1.0) and metrics["distinct_orders"] == 2
    runs = {0: {"metrics": {**metrics, "goals": 3.0}}, 1: {"metrics": {**metrics, "goals": 2.0}}}
    aggregated = kitchen.SPECS["kitchen_state"].metrics.aggregate(runs)
    assert aggregated["goals"] == 2.5 and aggregated["goals_std"] == pytest.approx(0.7071, abs=1e-4)


def test_task_success_reads_lerobots_per_task_successes_and_judges_its_targets():
    """The LIBERO spec's metric: LeRobot's `eval_policy_all` reports each task by its env task id; the success per
    task is named by the spec, the headline is the mean over the tasks, and the targets compare it with the best
    LeRobot peer's by the spec's margin (10 points)."""
    sys.path.insert(0, str(BENCHMARKS))
    from suite import TaskSuccess, Spec, targets

    metrics = TaskSuccess({3: "task 3", 7: "task 7"})
    info = {"per_task": [{"task_group": "libero_spatial", "task_id": 7, "metrics": {"successes": [True, False]}},
                         {"task_group": "libero_spatial", "task_id": 3, "metrics": {"successes": [True, True]}}],
            "overall": {"eval_s": 12.0}}
    one = metrics.of_evaluation(info)
    assert one["per_task"] == {"task 7": 50.0, "task 3": 100.0} and one["success"] == 75.0
    assert one["episodes"] == {"task 7": 2, "task 3": 2}
    other = {**one, "success": 65.0, "per_task": {"task 7": 30.0, "task 3": 100.0}}
    quest = metrics.aggregate({0: {"metrics": one}, 1: {"metrics": other}})
    assert quest["success"] == 70.0 and quest["success_std"] == pytest.approx(7.0711, abs=1e-4)
    assert quest["per_task"] == {"task 3": 100.0, "task 7": 40.0}
    act = metrics.aggregate({0: {"metrics": {**one, "success": 60.0}}})
    assert act["success_std"] is None
    spec = Spec(name="s", title="t", recipe={}, episode_length=1, env=lambda n: None, peers={"quest": (), "act": ()},
                modes={}, metrics=metrics, paper={}, paper_source="", target=80.0, target_peer="quest", margin=10.0)
    rows = targets(spec, {"quest": quest, "act": act})
    assert rows == [["quest >= 80 success (%, mean over tasks)", "70.00", "**no**"],
                    ["quest >= best LeRobot peer + 10", "70.00 vs 60.00", "yes"]]


def test_an_ablation_trains_as_its_peer_with_its_flags_and_alone_writes_its_own_results():
    sys.path.insert(0, str(BENCHMARKS))
    import kitchen
    from suite import peer_args, results_name, steps

    spec, budget = kitchen.SPECS["kitchen_state"], kitchen.MODES["quick"]
    ablated = peer_args(spec, "quest_vqbet_obs1", 7)
    assert ablated == [*peer_args(spec, "quest_vqbet", 7)[:-1], "--policy.n_obs_steps=1",
                       "--policy.tokenizer_steps=7"]  # after the preset's include, so the flag wins
    assert steps(spec, "quest_vqbet_obs1", budget, 10) == steps(spec, "quest_vqbet", budget, 10) == (20, 100)
    assert results_name(spec, "quick", ["quest_vqbet", "quest_vqbet_obs1"]) == "kitchen_state"
    assert results_name(spec, "quick", ["quest_vqbet_obs1"]) == "kitchen_state_quest_vqbet_obs1"


def test_a_setting_is_run_in_its_own_modes_and_refuses_anothers(tmp_path):
    """Image Kitchen has a capped budget of its own; `--long`, the state setting's, is refused for it by name
    before anything is recorded."""
    sys.path.insert(0, str(BENCHMARKS))
    import kitchen

    assert kitchen.SPECS["kitchen_image"].modes["quick"].demos < kitchen.SPECS["kitchen_state"].modes["quick"].demos
    proc = subprocess.run([sys.executable, str(BENCHMARKS / "kitchen.py"), "--setting", "kitchen_image", "--long",
                           "--work-dir", str(tmp_path / "work")], capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "--long: kitchen_image has the modes ['--quick']" in proc.stderr
    assert not (tmp_path / "work").exists()


def test_the_quickstart_benchmark_reads_the_scripts_own_defaults_and_stage_times():
    """benchmarks/quickstart.py measures scripts/quickstart.sh as shipped: it reads the settings from the script's
    `NAME=${NAME:-default}` lines and the wall times from the lines its `stage` function prints."""
    sys.path.insert(0, str(BENCHMARKS))
    import quickstart

    settings = quickstart.script_defaults(quickstart.SCRIPT.read_text())
    assert {"TASKS", "EPISODES", "STEPS", "TOKENIZER_STEPS", "EVAL_EPISODES"} <= set(settings)
    assert int(settings["TOKENIZER_STEPS"]) < int(settings["STEPS"]) and "," in settings["TASKS"]
    printed = subprocess.run(["bash", "-c", "set -e; eval \"$(grep '^stage()' \"$0\")\"; stage demo sleep 1; echo x",
                              str(quickstart.SCRIPT)], check=True, capture_output=True, text=True).stdout
    assert list(quickstart.stage_times(printed)) == ["demo"]
    assert quickstart.stage_times(printed)["demo"] in (1, 2)  # bash's SECONDS counts whole seconds
    for name in ("generate", "train", "eval"):  # the stages the results row reads
        assert f"stage {name} " in quickstart.SCRIPT.read_text()


def test_an_inference_ablation_evaluates_the_run_of_the_peer_it_names():
    sys.path.insert(0, str(BENCHMARKS))
    import kitchen
    from suite import base_peer, peer_args, run_dir, steps, trained_as

    spec, budget = kitchen.SPECS["kitchen_state"], kitchen.MODES["quick"]
    assert trained_as(spec, "quest_offset_replan8") == "quest_offset" and trained_as(spec, "quest") == "quest"
    assert base_peer(spec, "quest_offset_replan8") == base_peer(spec, "quest_offset") == "quest"
    assert run_dir(spec, "quest_offset_replan8", 0, Path("w")) == Path("w/quest_offset_seed0")
    assert steps(spec, "quest_offset_replan8", budget, 10) == steps(spec, "quest", budget, 10)
    assert "--policy.offset_head=true" in peer_args(spec, trained_as(spec, "quest_offset_replan8"), 7)


def test_a_few_shot_variant_runs_for_the_peer_it_names_only():
    sys.path.insert(0, str(BENCHMARKS))
    import metaworld_ml45 as bench

    mode = bench.dataclasses.replace(bench.MODES["large"], finetune_variants=("no_decoder_l1", "no_offset_loss"))
    assert bench.finetune_keys("quest_history5", mode) == ["fewshot", "no_decoder_l1"]
    assert bench.finetune_keys("quest_vqbet", mode) == ["fewshot", "no_offset_loss"]
    assert bench.finetune_keys("diffusion", mode) == ["fewshot"]
    checkpoint = Path("run/pretrained_model")
    assert bench.finetune_args("quest_vqbet", checkpoint) == [f"--policy.path={checkpoint}"]
    assert bench.finetune_args("quest_vqbet", checkpoint, "no_offset_loss")[1:] == ["--policy.offset_loss_weight=0"]
    assert bench.finetune_args("quest_history5", checkpoint)[1:] == list(bench.harness.QUEST_FINETUNE)
    assert bench.finetune_args("quest", checkpoint, "no_decoder_l1")[1:] == []


def test_a_second_pretraining_seed_keeps_runs_of_its_own_beside_seed_0s(tmp_path):
    """Seed 0's runs keep their names (kept work dirs are reused); another seed's, few-shot ones included, differ."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness
    import metaworld_ml45 as bench

    parser = harness.mode_parser(bench.__doc__, bench.MODES)
    first = harness.resolve_mode(parser.parse_args(["--large"]), bench.MODES)
    second = harness.resolve_mode(parser.parse_args(["--large", "--pretrain-seed", "1"]), bench.MODES)
    assert (first.pretrain_seed, second.pretrain_seed) == (0, 1)
    names = ("quest_multitask", "quest_fewshot_seed0")
    assert [bench.run_dir(tmp_path, n, first) for n in names] == [tmp_path / n for n in names]
    assert not {bench.run_dir(tmp_path, n, second) for n in names} & {tmp_path / n for n in names}
    assert "lerobot-train seed 1" in bench.budget(second, 100, 10)


def test_metaworld_runs_of_separate_calls_are_grouped_over_their_pretraining_seeds(tmp_path, monkeypatch):
    """`--combine`: a peer's runs at one budget become one row over their pretraining seeds, another budget another
    row; a pretraining seen again by a few-shot call joins its runs; other demonstrations or a run twice refused."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness
    import metaworld_ml45 as bench

    mode = bench.MODES["large"]
    meta = harness.machine_info(mode="large", seed=bench.SEED, eval_seed=bench.EVAL_SEED, train_frames=100,
                                budget="b", **bench.dataclasses.asdict(mode))

    def call(name, peers, success, fewshot=None, **changed):
        path = tmp_path / f"{name}.json"
        result = {"multitask": dict.fromkeys(mode.tasks, success), "curve": {}, "variants": {},
                  "train": {"wall_s": 60.0}, "fewshot": fewshot or {}}
        path.write_text(json.dumps({"meta": meta | changed, "results": {peer: result for peer in peers}}))
        return path

    older = {k: v for k, v in meta.items() if k != "pretrain_seed"}  # a file older than --pretrain-seed: seed 0
    seed0 = tmp_path / "seed0.json"
    seed0.write_text(json.dumps({"meta": older, "results": {"quest_offset": {
        "multitask": dict.fromkeys(mode.tasks, 80.0), "curve": {}, "variants": {}, "train": {"wall_s": 60.0},
        "fewshot": {}}}}))
    seed1 = call("seed1", ["quest_offset"], 90.0, pretrain_seed=1)
    shots = {"fewshot": [{"success": dict.fromkeys(mode.held_out, s)} for s in (70.0, 74.0)]}
    tuned = call("tuned", ["quest_offset"], 80.0, shots, shots=5)  # seed 0's pretraining again, fine-tuned from
    # A later call on the first few-shot seed again (reused) and a variant of it: the variant joins, the runs stay.
    variant = call("variant", ["quest_offset"], 80.0, {"fewshot": shots["fewshot"][:1],
                                                       "no_decoder_l1": shots["fewshot"][:1]}, shots=5)
    diffusion = call("diffusion", ["diffusion"], 30.0, prior_epochs=0)
    combined, groups = bench.combine([seed0, seed1, tuned, variant, diffusion])
    assert list(groups) == ["quest_offset (3 + 6 epochs)", "diffusion (3 epochs)"]
    assert groups["quest_offset (3 + 6 epochs)"]["pretrain_seeds"] == [0, 1]
    joined = groups["quest_offset (3 + 6 epochs)"]["runs"][0]["fewshot"]
    assert joined == {"fewshot": shots["fewshot"], "no_decoder_l1": shots["fewshot"][:1]}
    assert combined["shots"] == 5 and combined["combined_from"][-1] == str(diffusion)
    report = bench.combined_markdown(combined, harness.mode_from_meta(bench.Mode, combined), groups)
    assert "| quest_offset (3 + 6 epochs) | 0, 1 | 80.0, 90.0 | **85.0 ± 7.1** |" in report
    assert "| **overall** | 72.0 ± 2.8 |" in report and "| diffusion (3 epochs) | 0 | 30.0 | **30.0** |" in report
    assert "| quest_offset (3 + 6 epochs) multitask >= diffusion (3 epochs) + 10 points | 85.0 vs 30.0 | yes" in report
    # The machine line names the checkout the files were measured on where they share one (`git describe`).
    assert combined["code"] == meta["code"] and (f"code `{meta['code']}`" in report) == bool(meta["code"])
    assert bench.combine([seed1, call("elsewhere", ["quest"], 50.0, code="other")])[0]["code"] is None
    monkeypatch.setattr(sys, "argv", ["metaworld_ml45.py", "--combine", str(seed0), str(seed1), str(tuned),
                                      str(variant), str(diffusion), "--name", "combined",
                                      "--results-dir", str(tmp_path / "out")])
    bench.main()  # the command: the same tables, and the bars of every run with its spread over seeds
    assert (tmp_path / "out" / "combined.md").read_text() == report and (tmp_path / "out" / "combined.png").is_file()
    with pytest.raises(SystemExit, match="has quest_offset \\(3 \\+ 6 epochs\\) at pretraining seed 1 again"):
        bench.combine([seed1, call("again", ["quest_offset"], 91.0, pretrain_seed=1)])
    other_shots = {"fewshot": [{"success": dict.fromkeys(mode.held_out, 10.0)}]}  # seed 0 fine-tuned otherwise
    with pytest.raises(SystemExit, match="at pretraining seed 0 again"):
        bench.combine([tuned, call("other_shots", ["quest_offset"], 80.0, other_shots, shots=5)])
    with pytest.raises(SystemExit, match="other.json was measured differently .*: demos 50 \\(not 20\\)"):
        bench.combine([seed1, call("other", ["quest"], 50.0, demos=50)])
    with pytest.raises(SystemExit, match="take \\[5, 10\\] demonstrations"):
        bench.combine([tuned, call("ten", ["quest"], 50.0, shots, shots=10)])


def test_image_epoch_caps_name_a_peer_or_lerobots_image_peers():
    sys.path.insert(0, str(BENCHMARKS))
    import pusht as bench

    caps = [bench.image_cap(item) for item in ("10", "vqbet=5", "quest_vqbet=8")]
    assert bench.image_caps(caps) == {"vqbet": 5, "diffusion": 10, "act": 10, "quest_vqbet": 8}
    for bad, message in (("qest=3", "'qest' is not an image peer"), ("act=0", "positive integer")):
        with pytest.raises(bench.argparse.ArgumentTypeError, match=message):
            bench.image_cap(bad)


def test_a_modes_number_fields_are_flags_of_their_own_type():
    sys.path.insert(0, str(BENCHMARKS))
    import harness
    import pusht as bench

    parser = harness.mode_parser(bench.__doc__, bench.MODES)
    mode = harness.resolve_mode(parser.parse_args(["--medium", "--noise", "0.2", "--demos", "50"]), bench.MODES)
    assert (mode.noise, mode.demos, mode.prior_epochs) == (0.2, 50, bench.MODES["medium"].prior_epochs)
    with pytest.raises(SystemExit):
        parser.parse_args(["--demos", "0.5"])


def test_a_kept_recording_of_other_settings_is_refused_not_recorded_over(tmp_path):
    """The runs beside a recording were trained on it: recording over it would have a later call reuse them as if
    trained on the new demonstrations."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness

    root, kept = tmp_path / "pusht_image", {"env": "pusht", "episodes_per_task": 100, "noise": 0.05}
    root.mkdir()
    marker = tmp_path / "pusht_image.recorded.json"
    marker.write_text(json.dumps({"settings": kept, "expert": "100/100"}))
    assert harness.record(kept, root) == (root, "100/100")
    with pytest.raises(SystemExit, match=r"noise=0.05 \(asked: 0.2\).*another --work-dir"):
        harness.record({**kept, "noise": 0.2}, root)
    assert json.loads(marker.read_text())["settings"] == kept and root.is_dir()
    # A setting the marker leaves out (written before the field existed) is the generator's default.
    assert harness.record({**kept, "perturbation_labels": "executed", "video": True}, root) == (root, "100/100")
    with pytest.raises(SystemExit, match=r"perturbation_labels='executed' \(asked: 'expert'\)"):
        harness.record({**kept, "perturbation_labels": "expert"}, root)


def test_a_call_for_other_settings_than_the_modes_does_not_overwrite_its_results():
    sys.path.insert(0, str(BENCHMARKS))
    import pusht as bench

    assert bench.results_name("medium", ("state",), 0) == "pusht_medium"
    assert bench.results_name("medium", ("image",), 0) == "pusht_medium_image"
    assert bench.results_name("quick", ("state", "image"), 1) == "pusht_seed1"
    assert bench.results_name("quick", ("state",), 0) == "pusht_state"


def test_image_targets_hold_our_checkpoint_at_a_capped_peers_epochs_against_it():
    """A LeRobot peer capped at 10 epochs is compared with quest's 10-epoch checkpoint, not with its 35-epoch one."""
    sys.path.insert(0, str(BENCHMARKS))
    import pusht as bench

    def peer(epochs, last, curve):
        return {"epochs": epochs, "metrics": {"final_coverage": last, "pc_success": 0.0},
                "curve": {str(e): {"final_coverage": v, "pc_success": 0.0} for e, v in curve.items()}}

    results = {"image": {"quest": peer(35, 0.28, {10.0: 0.02, 35.0: 0.28}), "diffusion": peer(10, 0.05, {10.0: 0.05})}}
    rows = {name: (shown, met) for name, shown, met in bench.targets(results)}
    assert rows["image: quest final coverage >= diffusion's at 10 epochs"] == ("0.020 vs 0.050", "**no**")
    # A run of quest's own at that budget (--combine's own_runs) is compared instead of the longer run's checkpoint.
    results["image"]["quest"]["own_runs"] = {"10": peer(10, 0.1, {10.0: 0.1})}
    rows = {name: (shown, met) for name, shown, met in bench.targets(results)}
    assert rows["image: quest final coverage >= diffusion's at 10 epochs"] == ("0.100 vs 0.050", "yes")
    results["image"]["diffusion"] = peer(12, 0.05, {12.0: 0.05})
    with pytest.raises(ValueError, match="no checkpoint after 12 epochs"):
        bench.targets(results)
    results = {"image_png": {"quest": peer(35, 0.5, {10.0: 0.1, 35.0: 0.5}), "diffusion": peer(10, 0.05, {10.0: 0.05})}}
    rows = {name: (shown, met) for name, shown, met in bench.targets(results)}
    assert rows["image_png: quest final coverage >= diffusion's at 10 epochs"] == ("0.100 vs 0.050", "yes")


def test_combined_calls_sit_in_one_table_only_when_they_measured_alike(tmp_path):
    """`--combine`: peers of separate calls side by side; a call on other demonstrations, or a peer twice, refused."""
    sys.path.insert(0, str(BENCHMARKS))
    import pusht as bench

    meta = {key: 0 for key in bench.COMPARABLE} | {"max_epochs": {}}

    def call(name, meta, peers, caps=None):
        path = tmp_path / f"{name}.json"
        result = {"epochs": 10, "metrics": {"final_coverage": 0.1, "pc_success": 0.0}, "curve": {}}
        path.write_text(json.dumps({"meta": meta | {"max_epochs": caps or {}},
                                    "results": {"image": {peer: result for peer in peers}}}))
        return path

    quest, lerobot = call("quest", meta, ["quest"]), call("lerobot", meta, ["act", "diffusion"], {"image": {"act": 10}})
    combined, results = bench.combine([lerobot, quest])
    assert list(results["image"]) == ["quest", "diffusion", "act"]  # the setting's order, not the files'
    assert combined["max_epochs"] == {"image": {"act": 10}} and combined["combined_from"] == [str(lerobot), str(quest)]
    other = call("other", meta | {"frames": 7}, ["vqbet"])
    with pytest.raises(SystemExit, match="other.json was measured differently .*: frames 7 \\(not 0\\)"):
        bench.combine([quest, other])
    with pytest.raises(SystemExit, match="has image quest at 10 epochs again"):
        bench.combine([quest, quest])
    # quest again at other epochs (a run of its own at a capped peer's budget): kept beside its longest run, and
    # its cap is not the longest run's.
    longer = tmp_path / "longer.json"
    longer.write_text(json.dumps({"meta": meta, "results": {"image": {"quest": {
        "epochs": 35, "metrics": {"final_coverage": 0.3, "pc_success": 0.0}, "curve": {}}}}}))
    own = call("quest10", meta, ["quest"], {"image": {"quest": 10}})
    combined, results = bench.combine([own, longer, lerobot])
    assert results["image"]["quest"]["epochs"] == 35 and list(results["image"]["quest"]["own_runs"]) == ["10"]
    assert combined["max_epochs"] == {"image": {"act": 10}}
    # A file older than a comparable field is read at the field's default: it combines with the default only.
    older = call("older", {k: v for k, v in meta.items() if k != "perturbation_labels"}, ["quest_vqbet"])
    bench.combine([call("executed", meta | {"perturbation_labels": "executed"}, ["quest"]), older])
    with pytest.raises(SystemExit, match="perturbation_labels 'expert' \\(not 'executed'\\)"):
        bench.combine([older, call("dart", meta | {"perturbation_labels": "expert"}, ["quest"])])


def test_both_camera_settings_give_the_peers_the_same_flags():
    sys.path.insert(0, str(BENCHMARKS))
    import pusht as bench

    image, png = bench.SETTINGS["image"], bench.SETTINGS["image_png"]
    assert (png.obs_type, png.peers, png.video) == (image.obs_type, image.peers, False)
    assert bench.CAMERA_SETTINGS == ("image", "image_png")
    for setting in bench.CAMERA_SETTINGS:
        assert "--policy.crop_shape=[84,84]" in bench.peer_args("diffusion", setting, 0)
    assert "--policy.crop_shape=[84,84]" not in bench.peer_args("diffusion", "state", 0)


def test_every_inference_variant_sets_fields_its_peer_has():
    """An evaluation override with a misspelt field would add an attribute nothing reads, and the 'variant' would
    repeat the unchanged policy's numbers."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness
    import pusht as bench
    from lerobot.configs.policies import PreTrainedConfig

    import lerobot_policy_quest  # noqa: F401  (registers the policy types)

    for peer, overrides in bench.INFERENCE_VARIANTS.values():
        config = PreTrainedConfig.get_choice_class(peer)()
        harness.override_fields(config, overrides)
        assert all(getattr(config, name) == value for name, value in overrides.items())
    with pytest.raises(ValueError, match="'topk'"):
        harness.override_fields(PreTrainedConfig.get_choice_class("quest")(), {"topk": 1})


def test_a_second_process_waits_for_a_claimed_result_then_reuses_it(tmp_path):
    """Two benchmark processes on one --work-dir: the second neither recomputes nor removes what the first is
    still writing."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness

    path = tmp_path / "eval.json"
    second = (f"import sys; sys.path.insert(0, {str(BENCHMARKS)!r}); import harness, pathlib; "
              f"print(harness.cached_json(pathlib.Path({str(path)!r}), lambda: {{'by': 'second'}}))")
    with harness.claimed(path):
        proc = subprocess.Popen([sys.executable, "-c", second], stdout=subprocess.PIPE, text=True)
        assert "waiting for another process to finish" in proc.stdout.readline()
        path.write_text(json.dumps({"by": "first"}))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0 and out.strip() == "{'by': 'first'}"


@pytest.mark.slow
def test_an_interrupted_run_resumes_from_its_last_checkpoint(metaworld_dataset, tmp_path, capsys):
    """A benchmark killed mid-run (a session's end) continues its lerobot-train run from the last checkpoint on
    the next call with the same command, to the weights and optimizer state of a run never interrupted; a
    finished run is reused until the preset it includes changes, and then kept aside, not deleted. It resumes from
    a checkpoint kept only for resuming (`resume_every`), and a call without them is the same run."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness

    preset = tmp_path / "preset.yaml"
    preset.write_text("type: quest\ntokenizer_steps: 10\n")
    policy = [a for a in TINY_QUEST if not a.startswith(("--policy.type", "--policy.device", "--policy.push_to"))]
    args = dict(policy_args=[f"--policy=include {preset}", *policy], dataset=str(metaworld_dataset), steps=40,
                batch_size=4, seed=7, resume_every=2)
    call = ("import json, pathlib, sys; sys.path.insert(0, {bench!r}); import harness; a = json.loads({args!r}); "
            "a['dataset'] = pathlib.Path(a['dataset']); harness.train(output_dir=pathlib.Path({out!r}), **a)")
    interrupted = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-c", call.format(bench=str(BENCHMARKS), args=json.dumps(args),
                                                                out=str(interrupted))])
    last = interrupted / "checkpoints" / "last"
    deadline = time.monotonic() + 300
    while not last.is_symlink() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait(timeout=10)
    assert proc.returncode != 0, "the run finished before it could be interrupted"
    under_way = json.loads((tmp_path / "interrupted.under_way.json").read_text())
    assert under_way["wall_s"] > 0 and under_way["resumed_from"] == []

    args["dataset"] = metaworld_dataset
    resumed = harness.train(output_dir=interrupted, **args)
    assert len(resumed.resumed_from) == 1 and 0 < resumed.resumed_from[0] < 40
    assert resumed.wall_s > under_way["wall_s"] and not (tmp_path / "interrupted.under_way.json").exists()
    assert (tmp_path / "interrupted.train.log").read_text().count("cfg.steps=") == 2  # both pieces' logs kept
    uninterrupted = harness.train(output_dir=tmp_path / "uninterrupted", **{**args, "resume_every": None})
    assert uninterrupted.resumed_from == () and sorted(harness.checkpoints(tmp_path / "uninterrupted")) == [40]
    assert sorted(harness.checkpoints(interrupted)) == list(range(2, 41, 2))
    assert_same_training_state(interrupted / "checkpoints" / "000040", tmp_path / "uninterrupted" / "checkpoints" /
                               "000040", f"resumed from step {resumed.resumed_from[0]}")
    capsys.readouterr()
    assert harness.train(output_dir=interrupted, **args).resumed_from == resumed.resumed_from
    assert "reusing the finished run" in capsys.readouterr().out
    assert harness.train(output_dir=tmp_path / "uninterrupted", **args).resumed_from == ()  # saved less often
    assert "reusing the finished run" in capsys.readouterr().out
    with pytest.raises(ValueError, match="resume_every=3 must divide save_freq=10"):
        harness.train(output_dir=interrupted, **{**args, "save_freq": 10, "resume_every": 3})
    preset.write_text(preset.read_text() + "# a comment on the settings\n")  # the same settings: the same run
    assert harness.train(output_dir=interrupted, **args).resumed_from == resumed.resumed_from
    assert "reusing the finished run" in capsys.readouterr().out
    preset.write_text("type: quest\ntokenizer_steps: 20\n")
    assert harness.train(output_dir=interrupted, **args).resumed_from == ()
    assert "reusing" not in capsys.readouterr().out
    replaced = tmp_path / "interrupted.replaced"  # the run it replaced is kept, not deleted
    assert json.loads((replaced / "interrupted.result.json").read_text())["resumed_from"] == list(resumed.resumed_from)
    assert_same_training_state(replaced / "interrupted" / "checkpoints" / "000040",
                               tmp_path / "uninterrupted" / "checkpoints" / "000040", "the replaced run")
    assert json.loads((tmp_path / "interrupted.result.json").read_text())["inputs"] == harness.input_digests(
        args["policy_args"])


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is dead
    except FileNotFoundError:
        return False


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_benchmark_takes_its_children_with_it(tmp_path):
    """What a benchmark starts (pool workers, lerobot-train) dies with it, instead of holding the cores."""
    parent = (f"import subprocess, sys, time; sys.path.insert(0, {str(BENCHMARKS)!r}); import harness; "
              "child = subprocess.Popen(['sleep', '120'], preexec_fn=harness.die_with_parent); "
              "print(child.pid, flush=True); time.sleep(120)")
    proc = subprocess.Popen([sys.executable, "-c", parent], stdout=subprocess.PIPE, text=True)
    child = int(proc.stdout.readline())
    assert _alive(child)
    proc.kill()
    proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child)


@pytest.mark.slow
def test_pusht_benchmark_smoke(tmp_path):
    """Both settings, our two-stage peers and LeRobot's vqbet, one 5-step episode each (the numbers are not
    tested); a second call with the same kept work dir reuses every recording, run and evaluation."""
    args = ["--peers", "quest", "vqbet", "--demos", "1", "--tokenizer-epochs", "1", "--prior-epochs", "1",
            "--curve-every", "1", "--episodes", "1", "--episode-length", "5", "--eval-batch", "1",
            "--inference-variants", "top_1", "--training-resets", "--work-dir", str(tmp_path / "work")]
    out = _run("pusht.py", tmp_path, *args)
    assert set(out["results"]["state"]) == {"quest"} and set(out["results"]["image"]) == {"quest", "vqbet"}
    # An inference variant re-evaluates the last checkpoint of the peer it names, and only that one.
    assert set(out["results"]["image"]["quest"]["inference"]) == {"top_1"}
    assert out["results"]["image"]["vqbet"]["inference"] == {}
    # The tokenizer-stage checkpoint (epoch 1) of a two-stage peer is not evaluated; the last one is.
    assert list(out["results"]["image"]["quest"]["curve"]) == ["2.0"]
    assert "successful" in out["meta"]["expert"] and "recorded in" in out["meta"]["expert"]
    # --training-resets evaluates the last checkpoint again from the demonstrations' own first reset state.
    last = tmp_path / "work" / "state_quest" / "checkpoints" / "last"
    assert {"pusht_eval_1x5_seed1000.json", "pusht_eval_1x5_seed1000000.json"} <= {
        p.name for p in last.glob("pusht_eval_*.json")}
    assert "reset states of the first 1 demonstrations" in (tmp_path / "pusht.md").read_text()
    runs = sorted((tmp_path / "work").glob("*.result.json"))
    stamps = [p.stat().st_mtime_ns for p in runs]
    proc = subprocess.run([sys.executable, str(BENCHMARKS / "pusht.py"), *args, "--results-dir", str(tmp_path)],
                          check=True, capture_output=True, text=True, timeout=900)
    assert proc.stdout.count("reusing the finished run") == 3
    assert [p.stat().st_mtime_ns for p in runs] == stamps
    # The codec check reads the kept image quest run and its recording.
    subprocess.run([sys.executable, str(BENCHMARKS / "pusht_codec.py"), "--work-dir", str(tmp_path / "work"),
                    "--episodes", "1", "--results-dir", str(tmp_path)], check=True, capture_output=True, timeout=300)
    codec = json.loads((tmp_path / "pusht_codec.json").read_text())
    assert len(codec["codec_tv"]) == 1 and 0 <= codec["codec_tv"][0] <= 1 and codec["pixel_mean"][0] < 10
    # The fit check reads the same run, and records its new demonstrations into the work dir once.
    subprocess.run([sys.executable, str(BENCHMARKS / "pusht_fit.py"), "--work-dir", str(tmp_path / "work"),
                    "--episodes", "1", "--results-dir", str(tmp_path)], check=True, capture_output=True, timeout=600)
    fit = json.loads((tmp_path / "pusht_fit_image_quest.json").read_text())
    assert set(fit["results"]) == {"2.0 training demonstrations", "2.0 new demonstrations"}
    assert fit["results"]["2.0 new demonstrations"]["prior_ce"][0] > 0
    assert (tmp_path / "work" / "pusht_image_new.recorded.json").is_file()


def test_a_run_saved_more_often_than_its_curve_is_evaluated_only_on_the_curve(tmp_path):
    """`--save-every` checkpoints are for resuming: the curve stays the one `curve_every` asks for, plus the last."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness

    for step in (97, 194, 291, 388, 400):
        (tmp_path / "checkpoints" / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
    (tmp_path / "checkpoints" / "last").symlink_to(tmp_path / "checkpoints" / "000400")
    assert sorted(harness.curve_checkpoints(tmp_path, 194)) == [194, 388, 400]
    assert sorted(harness.curve_checkpoints(tmp_path, 0)) == [400]
    assert harness.curve_checkpoints(tmp_path, 194)[194] == tmp_path / "checkpoints" / "000194" / "pretrained_model"


def test_a_run_under_way_is_evaluated_at_the_curve_checkpoints_it_has_finished_saving(tmp_path):
    """`pusht.py --evaluate-saved` beside a training: not the newest save-every checkpoint as if it were the last, and
    not one lerobot-train is still writing (it moves `last` to a checkpoint once the checkpoint is whole)."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness

    for step in (97, 194, 291, 388, 485):
        (tmp_path / "checkpoints" / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
    (tmp_path / "checkpoints" / "last").symlink_to("000291")  # 388 and 485 are being written
    assert sorted(harness.curve_checkpoints(tmp_path, 194, total=1940)) == [194]
    (tmp_path / "checkpoints" / "last").unlink()
    (tmp_path / "checkpoints" / "last").symlink_to("000485")
    assert sorted(harness.curve_checkpoints(tmp_path, 194, total=1940)) == [194, 388]
    assert sorted(harness.curve_checkpoints(tmp_path, 194, total=485)) == [194, 388, 485]  # finished


def test_the_libero_spec_evaluates_the_tasks_and_camera_size_it_records():
    """The LIBERO benchmark trains on the generator's recording and evaluates on LeRobot's env: the same tasks, the
    camera size the generator records at, its episode length, and LIBERO's shipped init states (never recorded)."""
    sys.path.insert(0, str(BENCHMARKS))
    import libero_multitask

    from lerobot_quest.data.generate import ENV_DEFAULTS

    spec = libero_multitask.SPECS["libero_spatial"]
    env = spec.env(spec.episode_length)
    assert env.task == spec.recipe["suite"] and env.task_ids == spec.recipe["task_ids"] == list(spec.metrics.tasks)
    assert env.observation_height == env.observation_width == ENV_DEFAULTS["libero"].image_size
    assert spec.episode_length == ENV_DEFAULTS["libero"].episode_length and env.init_states
    assert spec.metrics.key == "success" and spec.target_peer == "quest"


def test_the_libero_transfer_spec_fine_tunes_on_held_out_tasks_it_never_pretrains_on():
    """QueST's protocol at a CPU's size: pretrained on tasks 0-7, evaluated on 8 and 9 (the only tasks its shots
    and its env hold), each seed's shots recorded from scenes apart from the other seeds'; quest fine-tunes as the
    authors' LIBERO recipe."""
    sys.path.insert(0, str(BENCHMARKS))
    import harness
    import libero_multitask
    import libero_transfer
    from suite import Transfer

    spec = libero_transfer.SPECS["libero_spatial_transfer"]
    pretrained, held_out = spec.recipe["task_ids"], spec.transfer.recipe["task_ids"]
    assert len(pretrained) == 8 and len(held_out) == 2 and not set(pretrained) & set(held_out)
    assert spec.env(spec.episode_length).task_ids == held_out == list(spec.metrics.tasks)
    assert spec.transfer.recipe["suite"] == spec.recipe["suite"] == spec.env(1).task
    assert spec.peers == libero_multitask.PEERS and spec.transfer.flags == {"quest": harness.QUEST_FINETUNE}
    budget = spec.modes["quick"]
    assert budget.shots == 5 and budget.finetune_epochs > 0
    # lerobot-quest-generate's libero reset seeds are 10^6 + seed + i: the seeds' shots never share a scene.
    starts = [Transfer.shot_seed(seed) for seed in range(budget.seeds)]
    assert all(b - a >= budget.shots for a, b in zip([0, *starts], starts))
