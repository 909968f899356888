"""Several processes and mixed precision: two-process `torchrun lerobot-train` runs of both policies (bf16 on the
CPU) whose replicas must agree and whose checkpoints must evaluate, the replica check on a real 2-process gloo
group, the synchronised residual-VQ codebook updates, and the quantisers under autocast."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import time
import traceback
import warnings
from pathlib import Path

import psutil
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from safetensors.torch import load_file

from lerobot_quest.modules.distributed import check_replicas
from lerobot_quest.tokenizers import make_tokenizer
from tests.conftest import (BIN, TINY_QUEST, TINY_VQBET, assert_evaluated, cli_env, eval_on_metaworld, load_json,
                            tiny_fsq, tiny_rvq, train_args)

RANKS = 2
# State-dict keys of the first residual layer (the checkpoint layout, not the library's attributes).
CODEBOOK = "rvq.layers.0._codebook.embed"
CLUSTER_SIZE = "layers.0._codebook.cluster_size"


# ---- two-process lerobot-train runs ----------------------------------------------------------------------


# torch's gloo teardown can deadlock once lerobot-train is done (pytorch/pytorch#56297): the DDP reducer, freed with
# the GIL held, drops the last reference to the process group, whose destructor joins a worker thread that waits for
# the GIL to free a finished collective's tensors. Seen in ~1 of 10 two-process runs on 2 busy cores, with LeRobot's
# own policies too, always after "End of training" (every checkpoint written): such a run is stopped, not failed.
EXIT_GRACE_S = 30


def torchrun_train(dataset: Path, output_dir: Path, *args: str, timeout: float = 600) -> str:
    """Two-process CPU (gloo) lerobot-train on a free port; returns stdout + stderr of all ranks."""
    log_path = output_dir.with_suffix(".log")
    with log_path.open("w") as log:
        proc = subprocess.Popen([str(BIN / "torchrun"), "--standalone", f"--nproc_per_node={RANKS}",
                                 str(BIN / "lerobot-train"), *train_args(dataset, output_dir), *args],
                                stdout=log, stderr=subprocess.STDOUT, env=cli_env(), start_new_session=True)
    start, ended = time.monotonic(), None
    try:
        while proc.poll() is None:
            now = time.monotonic()
            if ended is None and "End of training" in log_path.read_text():
                ended = now
            if ended is not None and now - ended > EXIT_GRACE_S:
                warnings.warn(f"torchrun lerobot-train did not exit {EXIT_GRACE_S} s after training ended (torch's "
                              "gloo teardown deadlock); stopped", RuntimeWarning, stacklevel=2)
                break
            assert now - start < timeout, f"torchrun lerobot-train still running after {timeout} s:\n" + \
                log_path.read_text()[-6000:]
            time.sleep(1)
        else:
            assert proc.returncode == 0, f"torchrun lerobot-train failed ({proc.returncode}):\n" + \
                log_path.read_text()[-6000:]
    finally:
        if proc.poll() is None:
            # torchrun starts each rank in a session of its own: its process group alone would leave a deadlocked
            # rank running (seen: one asleep 36 min after the suite had passed).
            ranks = psutil.Process(proc.pid).children(recursive=True)
            os.killpg(proc.pid, signal.SIGKILL)
            for rank in ranks:
                with contextlib.suppress(psutil.NoSuchProcess):
                    rank.kill()
            proc.wait()
    return log_path.read_text()


@pytest.mark.slow
@pytest.mark.parametrize("policy_args", [TINY_QUEST, TINY_VQBET], ids=["quest", "quest_vqbet"])
def test_two_process_bf16_training_keeps_replicas_identical_and_evaluates(policy_args, metaworld_dataset, tmp_path):
    out = tmp_path / "run"
    log = torchrun_train(metaworld_dataset, out, *policy_args, "--steps=4", "--policy.tokenizer_steps=2",
                         "--policy.replica_check_freq=2", "--policy.use_amp=true")
    assert "Effective batch size: 4 x 2 = 8" in log
    # Both stages ran, and every rank passed the replica check at the stage switch and at the last step.
    assert "stage:1.000" in log and "stage:2.000" in log
    for step in ("step 2 (end of the tokenizer stage)", "step 4"):
        for rank in range(RANKS):
            assert re.search(rf"replica check at {re.escape(step)}: rank {rank} of {RANKS} holds the same \d+ ",
                             log), (step, rank, log[-3000:])
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    assert load_json(checkpoint / "config.json")["use_amp"] is True
    assert int(load_file(checkpoint / "model.safetensors")["training_step"]) == 4
    # The saved config asks lerobot-eval for autocast too (use_amp=true).
    assert_evaluated(eval_on_metaworld(checkpoint, tmp_path / "eval"), n_episodes=2)


# ---- a real 2-process gloo group -------------------------------------------------------------------------


def small_rvq(**overrides):
    """A residual-VQ tokenizer in train mode, at the sizes the gloo scenarios below were written for."""
    return make_tokenizer(tiny_rvq(action_dim=3, hidden_dim=16, latent_dim=8, **overrides)).train()


def shared_batch() -> tuple[torch.Tensor, torch.Tensor]:
    """16 chunks in two halves (one per rank), three of them starting in padding (masked out of the EMA)."""
    generator = torch.Generator().manual_seed(3)
    actions = torch.rand(16, 4, 3, generator=generator) * 2 - 1
    pad = torch.zeros(16, 4, dtype=torch.bool)
    pad[[1, 9, 12]] = True
    return actions, pad


def ema_state(tokenizer) -> dict[str, torch.Tensor]:
    return {name: buffer.clone() for name, buffer in tokenizer.rvq.named_buffers()
            if name.rsplit(".", 1)[-1] in ("embed", "cluster_size", "embed_avg")}


def _worker(rank: int, store: str, results: str) -> None:
    """Every scenario on one rank of a gloo group; outcomes (or the error) go to results/rank{rank}.pt."""
    outcome = {}
    try:
        torch.set_num_threads(1)  # as DataLoader workers do: no OpenMP pool inherited across the fork
        dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=RANKS)
        actions, pad = shared_batch()
        half = slice(rank * 8, (rank + 1) * 8)

        # The synchronised EMA update of this rank's half of the batch.
        torch.manual_seed(0)
        tokenizer = small_rvq(kmeans_init=False, dead_code_threshold=0.0)
        tokenizer.compute_loss(actions[half], pad[half])
        outcome["ema"] = ema_state(tokenizer)

        # k-means initialisation and dead-code revival on different data per rank leave identical codebooks.
        torch.manual_seed(0)
        tokenizer = small_rvq(kmeans_init=True, dead_code_threshold=0.9)
        torch.manual_seed(100 + rank)  # each rank samples on its own, as under lerobot-train
        tokenizer.compute_loss(torch.rand(8, 4, 3) * 2 - 1)
        # Then a narrow band of actions, different per rank: most codes fall below the revival threshold.
        for step in range(2):
            tokenizer.compute_loss(torch.full((8, 4, 3), 0.5 - rank) + 0.01 * torch.randn(8, 4, 3))
        sizes = ema_state(tokenizer)[CLUSTER_SIZE]
        outcome["expired"] = int((sizes < sizes.mean() * tokenizer.config.dead_code_threshold).sum())
        tokenizer.compute_loss(torch.rand(8, 4, 3) * 2 - 1)  # revives the expired codes
        outcome["checked"] = check_replicas(tokenizer, "step 3")

        # A batch with no block inside an episode is refused instead of leaving the other ranks waiting.
        try:
            tokenizer.compute_loss(actions[:2], torch.ones(2, 4, dtype=torch.bool))
        except ValueError as err:
            outcome["all_padding"] = str(err)

        # A codebook that drifts on one rank is caught, and named, on every rank.
        with torch.no_grad():
            if rank == 1:
                tokenizer.get_buffer(CODEBOOK)[0, 3, 1] += 1e-6
        try:
            check_replicas(tokenizer, "step 4")
        except RuntimeError as err:
            outcome["perturbed"] = str(err)
    except Exception:  # reported to the test, which fails with it
        outcome["error"] = traceback.format_exc()
    finally:
        torch.save(outcome, Path(results) / f"rank{rank}.pt")
        if dist.is_initialized():
            dist.destroy_process_group()


@pytest.fixture(scope="module")
def gloo_results(tmp_path_factory) -> list[dict]:
    tmp = tmp_path_factory.mktemp("gloo")
    # Forked, the ranks start with this process's imports instead of importing torch and LeRobot again.
    # Python warns about forking a multi-threaded process; the ranks use one thread (see _worker).
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "This process .* is multi-threaded", DeprecationWarning)
        mp.start_processes(_worker, args=(str(tmp / "store"), str(tmp)), nprocs=RANKS, join=True,
                           start_method="fork")
    results = [torch.load(tmp / f"rank{rank}.pt") for rank in range(RANKS)]
    for rank, outcome in enumerate(results):
        assert "error" not in outcome, f"rank {rank}:\n{outcome['error']}"
    return results


def test_replica_check_passes_synchronised_codebooks_and_names_a_perturbed_one(gloo_results):
    for rank, outcome in enumerate(gloo_results):
        assert outcome["checked"] > 0 and outcome["expired"] > 0
        assert "every action block of this batch is padding" in outcome.get("all_padding", "")
        message = outcome.get("perturbed", "")
        assert f"tensor '{CODEBOOK}' differs between rank 0 and rank(s) [1]" in message, (rank, message)


def test_distributed_ema_update_equals_one_process_on_the_whole_batch(gloo_results):
    actions, pad = shared_batch()
    torch.manual_seed(0)
    whole = small_rvq(kmeans_init=False, dead_code_threshold=0.0)
    whole.compute_loss(actions, pad)
    torch.manual_seed(0)
    one_half = small_rvq(kmeans_init=False, dead_code_threshold=0.0)
    one_half.compute_loss(actions[:8], pad[:8])
    for rank, outcome in enumerate(gloo_results):
        for name, value in ema_state(whole).items():
            torch.testing.assert_close(outcome["ema"][name], value, rtol=1e-5, atol=1e-6, msg=f"rank {rank} {name}")
    # Without the all-reduce a rank would have applied its own half only, which is a different update.
    assert not torch.allclose(ema_state(one_half)[CLUSTER_SIZE], ema_state(whole)[CLUSTER_SIZE])


# ---- mixed precision -------------------------------------------------------------------------------------


def test_quantisers_under_bf16_autocast_equal_float32():
    torch.manual_seed(0)
    fsq = make_tokenizer(tiny_fsq(action_dim=3)).eval()
    rvq = small_rvq()
    rvq.compute_loss(torch.rand(16, 4, 3) * 2 - 1)  # k-means-initialise the codebooks
    rvq.eval()
    fsq_latents, rvq_latents = torch.randn(4, 2, 32), torch.randn(4, 1, 8)
    fsq_codes = torch.randint(0, fsq.codebook_size, (4, 2))
    rvq_codes = torch.randint(0, rvq.codebook_size, (4, rvq.tokens_per_chunk))

    def quantiser_outputs():
        return [*fsq.quantize_latents(fsq_latents), fsq.codes_to_latents(fsq_codes),
                *rvq.quantize_latents(rvq_latents), rvq.codes_to_latents(rvq_codes)]

    reference = quantiser_outputs()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        mixed = quantiser_outputs()
        raw_library = fsq.fsq(fsq_latents)[0]  # the library alone disables autocast on CUDA only
    for want, got in zip(reference, mixed, strict=True):
        assert got.dtype == want.dtype and torch.equal(got, want)
    assert raw_library.dtype == torch.bfloat16
