"""`lerobot-quest-policy-server`: LeRobot's own async-inference `PolicyServer`, admitting plugin policy types.

LeRobot's server (`lerobot.async_inference.policy_server`) refuses every policy type that is not in its hard-coded
`lerobot.async_inference.constants.SUPPORTED_POLICIES` list, plugins included, and has no other seam. This entry
point imports the installed plugins (as every LeRobot CLI does), appends their registered policy types to that
one list object in place (the server module imported the same object, so it sees them) and runs LeRobot's
`serve` unchanged, with LeRobot's flags (`--host`, default localhost, `--port`, `--fps`, `--inference_latency`,
`--obs_queue_timeout`).

LeRobot's transport unpickles whatever a client sends: serve only on localhost or a trusted network.
"""

from __future__ import annotations

from lerobot.configs.policies import PreTrainedConfig
from lerobot.utils.import_utils import register_third_party_plugins

from lerobot_quest.extras import exits_on_missing_extra, require

ASYNC = "LeRobot's async inference (gRPC)"


def plugin_policy_types() -> list[str]:
    """The registered policy types whose configs come from outside LeRobot (this package's and other plugins')."""
    return sorted(name for name, cls in PreTrainedConfig.get_known_choices().items()
                  if not cls.__module__.startswith("lerobot."))


def admit_plugin_policies() -> list[str]:
    """Import the plugins and add their policy types to LeRobot's SUPPORTED_POLICIES; returns that list."""
    import lerobot_quest  # noqa: F401  (registers ours even when the package is not installed as a distribution)

    register_third_party_plugins()
    supported = require("lerobot.async_inference.constants", "deploy", ASYNC).SUPPORTED_POLICIES
    supported.extend(t for t in plugin_policy_types() if t not in supported)
    return supported


@exits_on_missing_extra("lerobot-quest-policy-server")
def main() -> None:
    admit_plugin_policies()
    require("lerobot.async_inference.policy_server", "deploy", ASYNC).serve()


if __name__ == "__main__":
    main()
