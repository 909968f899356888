"""Reading released dataset files defensively: every problem names the file and the key it concerns."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_quest.extras import require


class ConvertInputError(ValueError):
    """A source file is missing, unreadable, or does not have the released layout."""


@dataclass
class ConvertConfig:
    """Flags shared by every format (`lerobot-quest-convert <format> --input=... --root=... --repo_id=...`)."""

    # The released file or folder to read (what it must be is said by each format).
    input: Path = Path("data/source")
    # Output folder of the LeRobotDataset (must not exist unless overwrite) and the repo id written into it.
    root: Path = Path("data/converted")
    repo_id: str = "local/converted"
    # Replace an existing dataset at `root` (only once the new one is complete).
    overwrite: bool = False
    # Store camera frames as video (AV1 mp4, LeRobot's layout for its hosted datasets): training decodes only the
    # frames it asks for. false: PNG inside the parquet rows, which LeRobot decodes for every step of an action
    # chunk (BENCHMARKS.md, data loading).
    video: bool = True


def require_file(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise ConvertInputError(f"{what} not found: {path}")
    return path


def check_shape(array, shape: tuple, key: str, source: Path) -> None:
    """`shape` may hold None for "any length"; a mismatch names the key, the file and both shapes."""
    actual = tuple(array.shape)
    if len(actual) != len(shape) or any(s is not None and s != a for s, a in zip(shape, actual)):
        wanted = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ConvertInputError(f"{source}: {key!r} has shape {actual}, expected {wanted}")


def check_length(array, length: int, key: str, source: Path, reference: str) -> None:
    if array.shape[0] != length:
        raise ConvertInputError(f"{source}: {key!r} has {array.shape[0]} steps but {reference!r} has {length}")


def check_finite(array: np.ndarray, key: str, source: Path) -> None:
    if not np.isfinite(array).all():
        raise ConvertInputError(f"{source}: {key!r} contains NaN or infinite values")


def read_array(array, key: str, source: Path, index=()) -> np.ndarray:
    """`array[index]` of an HDF5 dataset or zarr array as numpy; a damaged chunk is reported with key and file."""
    try:
        return np.asarray(array[index])
    except Exception as error:  # h5py raises OSError, the zarr codecs ValueError/RuntimeError/...
        raise ConvertInputError(f"{source}: cannot read {key!r} ({type(error).__name__}: {error})") from error


def load_npy(path: Path, what: str) -> np.ndarray:
    """Memory-map a .npy file (shapes are checked before anything is read)."""
    require_file(path, what)
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as error:  # numpy raises ValueError/OSError/EOFError/... for broken files
        raise ConvertInputError(f"{path}: cannot read {what} as a .npy array ({error})") from error


def load_padded_npy(folder: Path, widths: dict[str, int], mask_name: str,
                    time_major: bool) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Padded per-episode arrays `<name>.npy` (T, N, width) or (N, T, width) plus a `<mask_name>.npy` existence mask.

    Returns episode-major (N, T, width) memory maps by name and the episode lengths the mask gives.
    """
    if not folder.is_dir():
        raise ConvertInputError(f"dataset folder not found: {folder}")
    mask_path = folder / f"{mask_name}.npy"
    mask = load_npy(mask_path, f"{mask_name}.npy")
    check_shape(mask, (None, None), mask_name, mask_path)
    arrays = {}
    for name, width in widths.items():
        arrays[name] = load_npy(folder / f"{name}.npy", f"{name}.npy")
        check_shape(arrays[name], (*mask.shape, width), name, folder / f"{name}.npy")  # as stored, like the mask
    if time_major:
        mask, arrays = mask.T, {name: np.swapaxes(array, 0, 1) for name, array in arrays.items()}
    lengths = mask_lengths(mask, mask_name, mask_path)
    if (lengths == 0).any():
        raise ConvertInputError(f"{mask_path}: episode {np.flatnonzero(lengths == 0)[0]} has no steps")
    return arrays, lengths


def mask_lengths(mask: np.ndarray, key: str, source: Path) -> np.ndarray:
    """Episode lengths from a (N, T) existence mask, which must be a run of ones followed by zeros per episode."""
    mask = np.asarray(mask) > 0.5
    lengths = mask.sum(axis=1)
    prefix = np.arange(mask.shape[1])[None, :] < lengths[:, None]
    bad = np.flatnonzero((mask != prefix).any(axis=1))
    if bad.size:
        raise ConvertInputError(f"{source}: {key!r} row {bad[0]} is not a prefix of ones (episode steps must be "
                                f"contiguous from the start); is the file's axis order the expected one?")
    return lengths


@contextmanager
def open_hdf5(path: Path, what: str) -> Iterator:
    """Open an HDF5 file read-only for a `with` block; a truncated or non-HDF5 file, and a damaged one whose
    groups cannot be listed or read inside the block (h5py's OSError/RuntimeError), are reported with the file."""
    h5py = require("h5py", "convert", "reading HDF5 files")
    require_file(path, what)
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise ConvertInputError(f"{path}: cannot open {what} as HDF5 ({error})") from error
    try:
        with handle:
            yield handle
    except (OSError, RuntimeError) as error:
        raise ConvertInputError(f"{path}: the {what} is damaged, its HDF5 structure cannot be read "
                                f"({type(error).__name__}: {error})") from error


def hdf5_item(group, key: str, source: Path, kind: str = "dataset"):
    """`group[key]`, which must exist and be a dataset (or a group); errors give the full HDF5 path."""
    h5py = require("h5py", "convert", "reading HDF5 files")
    name = f"{group.name.rstrip('/')}/{key}".lstrip("/")
    if key not in group:
        raise ConvertInputError(f"{source}: missing {kind} {name!r}")
    item = group[key]
    expected = h5py.Dataset if kind == "dataset" else h5py.Group
    if not isinstance(item, expected):
        raise ConvertInputError(f"{source}: {name!r} is not an HDF5 {kind}")
    return item
