"""`lerobot-quest-convert <format> --input=... --root=... --repo_id=... [--overwrite=true]`.

Converts a benchmark's released demonstrations into a LeRobotDataset v3.0 whose features line up with the
matching env's observations (formats and layouts: each module's docstring):

    libero          LIBERO task HDF5 file(s)                        -> --env.type=libero
    vqbet-kitchen   VQ-BeT bundle relay_kitchen/*.npy               -> --env.type=kitchen
    vqbet-ant       VQ-BeT bundle multimodal-Ant *.npy              -> --env.type=ant_multimodal
    pusht-zarr      Diffusion Policy pusht_cchi_v7_replay.zarr      -> --env.type=pusht
    minari-kitchen  Minari/D4RL Franka Kitchen main_data.hdf5       -> --env.type=kitchen

Every input is checked (keys, shapes, lengths) before writing; the dataset is built beside `--root` and moved
there only when complete; an existing `--root` is kept unless `--overwrite=true`.
"""

from __future__ import annotations

import importlib
import logging
import sys

import draccus
from lerobot.utils.utils import init_logging

from lerobot_quest.data.convert.inputs import ConvertInputError
from lerobot_quest.extras import MissingExtra, exits_on_missing_extra

# format -> (module, config class, converter, the extras it needs). A format's module is imported only when it
# is chosen, so each format needs only its own extras.
FORMATS = {
    "libero": ("libero", "LiberoConvertConfig", "convert_libero", "libero"),
    "vqbet-kitchen": ("vqbet_kitchen", "RelayKitchenConvertConfig", "convert_relay_kitchen", "convert,kitchen"),
    "vqbet-ant": ("vqbet_ant", "AntConvertConfig", "convert_ant", "convert"),
    "pusht-zarr": ("pusht", "PushTConvertConfig", "convert_pusht", "convert"),
    "minari-kitchen": ("minari_kitchen", "MinariKitchenConvertConfig", "convert_minari_kitchen", "convert,kitchen"),
}


def load_format(name: str):
    """(config class, converter) of a format; a missing package is named with the extra that installs it."""
    module_name, config_name, convert_name, extras = FORMATS[name]
    try:
        module = importlib.import_module(f"{__name__}.{module_name}")
    except ModuleNotFoundError as error:
        raise MissingExtra(f"lerobot-quest-convert {name}", extras, error) from error
    return getattr(module, config_name), getattr(module, convert_name)


@exits_on_missing_extra("lerobot-quest-convert")
def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    usage = (f"usage: lerobot-quest-convert {{{','.join(FORMATS)}}} --input=... --root=... --repo_id=...  "
             f"(<format> --help: its flags)")
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__ + "\n" + usage)
        raise SystemExit(0)
    if not argv or argv[0] not in FORMATS:
        print(__doc__, file=sys.stderr)
        given = f"unknown format {argv[0]!r}; " if argv else ""
        raise SystemExit(f"lerobot-quest-convert: {given}{usage}")
    init_logging()
    config_cls, convert = load_format(argv[0])
    cfg = draccus.parse(config_cls, args=argv[1:])
    try:
        dataset = convert(cfg)
    except (ConvertInputError, FileExistsError) as error:
        raise SystemExit(f"lerobot-quest-convert {argv[0]}: {error}") from error
    logging.info("wrote %d episodes (%d frames) to %s", dataset.num_episodes, dataset.num_frames, cfg.root)


if __name__ == "__main__":
    main()
