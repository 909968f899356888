"""Pinned numbers: both stages of every policy, trained as lerobot-train trains them (its update step, the
policy's optimiser and schedule presets) on a fixed synthetic batch, then sampled with a fixed seed, give the
losses and actions recorded below. A refactoring that keeps behaviour keeps these numbers.

The expected values were produced by this file's `pinned_run` on the code of commit c4dca34 (before the
two-stage core and the tokenizer contract were reworked), on CPU with torch's default float32 settings:
    python -c "from tests.test_pinned_actions import CASES, pinned_run; [print(c, pinned_run(c)) for c in CASES]"
"""

from __future__ import annotations

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_quest.policies.quest.configuration_quest import QuestConfig
from lerobot_quest.policies.quest.modeling_quest import QuestPolicy
from lerobot_quest.policies.quest_vqbet.configuration_quest_vqbet import QuestVQBeTConfig
from lerobot_quest.policies.quest_vqbet.modeling_quest_vqbet import QuestVQBeTPolicy
from lerobot_quest.tokenizers import FSQTokenizerConfig, ResidualVQTokenizerConfig
from lerobot_quest.tokenizers.normalization import ActionNormalization

INPUTS = {"observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 16, 16)),
          "observation.state": PolicyFeature(FeatureType.STATE, (5,))}
ACTION = {"action": PolicyFeature(FeatureType.ACTION, (3,))}
NORMALIZATION = ActionNormalization(min=[-1.0, -0.5, -2.0], max=[1.0, 1.5, 2.0])
TOKENIZER_STEPS, STEPS, BATCH = 2, 4, 4
QUEST = dict(device="cpu", embed_dim=16, n_layers=1, n_heads=2, resnet_layers=1, num_keypoints=4,
             image_feature_dim=8, low_dim_feature_dim=8, n_action_steps=2, tokenizer_steps=TOKENIZER_STEPS,
             task_names=["open the door", "press the button"], dropout=0.1)
VQBET = dict(device="cpu", embed_dim=16, n_layers=1, n_heads=2, gpt_output_dim=16, head_hidden_dims=[16],
             resnet_layers=1, num_keypoints=4, image_feature_dim=8, low_dim_feature_dim=8, n_obs_steps=2,
             tokenizer_steps=TOKENIZER_STEPS)
FSQ = dict(chunk_size=8, hidden_dim=16, n_heads=2, encoder_layers=1, decoder_layers=1, fsq_levels=[5, 3])
RVQ = dict(hidden_dim=16, latent_dim=8, codebook_size=8)
CASES = {
    "quest_fsq": lambda: QuestPolicy(_config(QuestConfig, QUEST, FSQTokenizerConfig(**FSQ))),
    "quest_fsq_decoder_l1": lambda: QuestPolicy(_config(QuestConfig, {**QUEST, "decoder_l1_weight": 10.0},
                                                        FSQTokenizerConfig(**FSQ))),
    "quest_rvq": lambda: QuestPolicy(_config(QuestConfig, QUEST,
                                             ResidualVQTokenizerConfig(chunk_size=8, block_size=4, **RVQ))),
    "quest_vqbet": lambda: QuestVQBeTPolicy(_config(QuestVQBeTConfig, VQBET, ResidualVQTokenizerConfig(
        chunk_size=3, **RVQ))),
}


def _config(config_cls, sizes: dict, tokenizer):
    tokenizer.normalization = NORMALIZATION
    config = config_cls(**sizes, tokenizer=tokenizer)
    config.input_features, config.output_features = dict(INPUTS), dict(ACTION)
    return config


def _batch(policy, generator: torch.Generator) -> dict:
    frames = policy.config.n_obs_steps
    actions = len(policy.config.action_delta_indices)
    pad = torch.zeros(BATCH, actions, dtype=torch.bool)
    pad[1, -2:] = True  # a chunk that runs past the end of its episode
    return {"observation.images.front": torch.rand(BATCH, frames, 3, 16, 16, generator=generator),
            "observation.state": torch.rand(BATCH, frames, 5, generator=generator),
            "action": torch.rand(BATCH, actions, 3, generator=generator) * 2 - 1, "action_is_pad": pad,
            "task": ["press the button", "open the door"] * (BATCH // 2)}


def pinned_run(case: str) -> dict[str, list]:
    """Build the case's policy with seed 0, take STEPS lerobot-train updates (forward, backward, clip, AdamW and
    schedule presets, `update`) on one fixed batch, then sample three actions per batch element with seed 1."""
    torch.manual_seed(0)
    policy = CASES[case]()
    generator = torch.Generator().manual_seed(0)
    batch = _batch(policy, generator)
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    scheduler = policy.config.get_scheduler_preset().build(optimizer, STEPS)
    losses = []
    for _ in range(STEPS):
        policy.train()
        loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), policy.config.optimizer_grad_clip_norm)
        optimizer.step()
        optimizer.zero_grad()
        scheduler.step()
        policy.update()
        losses.append(loss.item())
    policy.eval()
    policy.reset()
    torch.manual_seed(1)
    actions = []
    for _ in range(3):
        frame = {"observation.images.front": torch.rand(2, 3, 16, 16, generator=generator),
                 "observation.state": torch.rand(2, 5, generator=generator), "task": ["press the button"] * 2}
        actions.append(policy.select_action(frame).flatten().tolist())
    return {"losses": losses, "actions": actions}


EXPECTED = {
    "quest_fsq": {
        "losses": [0.6127915382385254, 0.5913732051849365, 2.669980764389038, 2.7515270709991455],
        "actions": [[0.16509854793548584, 0.4706612229347229, 1.1294159889221191, 0.15980303287506104,
                     0.4734588861465454, 1.036832571029663],
                    [0.2912590503692627, 0.32943975925445557, 1.2289910316467285, 0.28311336040496826,
                     0.33694183826446533, 1.1385481357574463],
                    [0.15980303287506104, 0.4734588861465454, 1.036832571029663, 0.15980303287506104,
                     0.4734588861465454, 1.036832571029663]]},
    "quest_fsq_decoder_l1": {
        "losses": [0.6127915382385254, 0.5913732051849365, 8.276719093322754, 8.423774719238281],
        "actions": [[0.16406536102294922, 0.4641653299331665, 1.112443447113037, 0.1588674783706665,
                     0.46686142683029175, 1.0203616619110107],
                    [0.2897300720214844, 0.3238186836242676, 1.212158203125, 0.28169941902160645,
                     0.33114129304885864, 1.1221592426300049],
                    [0.1588674783706665, 0.46686142683029175, 1.0203616619110107, 0.1588674783706665,
                     0.46686142683029175, 1.0203616619110107]]},
    "quest_rvq": {
        "losses": [0.4647057056427002, 0.4645438492298126, 2.30893874168396, 2.287619113922119],
        "actions": [[0.1303844451904297, 0.4888758659362793, 0.05107569694519043, 0.1304330825805664,
                     0.4886479377746582, 0.05069994926452637],
                    [-0.10035526752471924, 0.44477927684783936, 0.006343841552734375, -0.10062873363494873,
                     0.44469553232192993, 0.0067026615142822266],
                    [0.1304330825805664, 0.4886479377746582, 0.05069994926452637, 0.1304330825805664,
                     0.4886479377746582, 0.05069994926452637]]},
    "quest_vqbet": {
        "losses": [0.5671650767326355, 0.5647942423820496, 64.6165771484375, 64.07524871826172],
        "actions": [[-0.35145682096481323, 0.6024813652038574, 0.09932065010070801, 0.03719353675842285,
                     0.825119137763977, -0.22159981727600098],
                    [-0.3320756256580353, 0.4969034790992737, -1.0681054592132568, -0.3110272288322449,
                     0.41330599784851074, -0.25864267349243164],
                    [0.16953594982624054, 0.34192827343940735, 0.049241065979003906, 0.10878700017929077,
                     0.5658437609672546, -0.4067349433898926]]},
}


@pytest.mark.parametrize("case", list(CASES))
def test_losses_and_actions_are_the_pinned_ones(case):
    result = pinned_run(case)
    torch.testing.assert_close(torch.tensor(result["losses"]), torch.tensor(EXPECTED[case]["losses"]),
                               rtol=0, atol=1e-5)
    torch.testing.assert_close(torch.tensor(result["actions"]), torch.tensor(EXPECTED[case]["actions"]),
                               rtol=0, atol=1e-5)
