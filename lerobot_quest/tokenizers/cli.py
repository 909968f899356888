"""`lerobot-quest-tokenizer {train,plot} --flag=value ...` (draccus, LeRobot-style dotted flags).

    lerobot-quest-tokenizer train --dataset.repo_id=lerobot/pusht --tokenizer.type=fsq --steps=20000 \\
        --output_dir=outputs/tokenizer/pusht [--push_to_hub=true --repo_id=me/pusht-fsq]
    lerobot-quest-tokenizer plot --tokenizer_path=outputs/tokenizer/pusht/tokenizer \\
        --dataset.repo_id=lerobot/pusht --output_dir=outputs/tokenizer/pusht/plots
"""

from __future__ import annotations

import sys

import draccus
from lerobot.utils.utils import init_logging

import lerobot_quest  # noqa: F401  (registers tokenizer types for --tokenizer.type)
from lerobot_quest.extras import exits_on_missing_extra
from lerobot_quest.tokenizers.inspection import PlotTokenizerConfig, plot_tokenizer
from lerobot_quest.tokenizers.training import PushError, TrainTokenizerConfig, train_tokenizer

COMMANDS = {"train": (TrainTokenizerConfig, train_tokenizer), "plot": (PlotTokenizerConfig, plot_tokenizer)}


@exits_on_missing_extra("lerobot-quest-tokenizer")
def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    usage = f"usage: lerobot-quest-tokenizer {{{','.join(COMMANDS)}}} --flag=value ...  (<command> --help: its flags)"
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__ + "\n" + usage)
        raise SystemExit(0)
    if not argv or argv[0] not in COMMANDS:
        print(__doc__, file=sys.stderr)
        given = f"unknown command {argv[0]!r}; " if argv else ""
        raise SystemExit(f"lerobot-quest-tokenizer: {given}{usage}")
    init_logging()
    config_cls, run = COMMANDS[argv[0]]
    cfg = draccus.parse(config_cls, args=argv[1:])
    try:
        run(cfg)
    except (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, PushError) as error:
        raise SystemExit(f"lerobot-quest-tokenizer {argv[0]}: {error}") from error


if __name__ == "__main__":
    main()
