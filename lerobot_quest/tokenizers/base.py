"""The action-tokenizer interface both policies and the tokenizer tooling go through.

A tokenizer maps a normalised action chunk (B, chunk_size, action_dim) to a flat sequence of
`tokens_per_chunk` integer codes, each in [0, codebook_size), and back. Priors only ever see that flat code
sequence, so any tokenizer works under any prior (the QueST paper's FSQ-vs-VQ ablation is a config switch).

What a policy may use is declared here: `encode`, `decode`, `compute_loss`, the sizes (`codebook_size`,
`tokens_per_chunk`, `token_steps`, `token_layers`, `prefix_codes`), `normalize` / `unnormalize` and
`fine_tunable_decoder`. A tokenizer implements the four steps `encode` and `decode` are made of
(`_encode_normalized`, `quantize_latents`, `codes_to_latents`, `decode_latents`) and registers itself once with
`register_tokenizer`; the checks of actions and codes are the base's.
"""

from __future__ import annotations

import abc
import json
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import draccus
import torch
from safetensors import SafetensorError
from safetensors.torch import load_model, save_model
from torch import Tensor, nn

from lerobot_quest.tokenizers.normalization import ActionNormalization

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
# Held-out metrics `lerobot-quest-tokenizer train` writes beside the weights.
METRICS_NAME = "metrics.json"
# What a tokenizer folder holds, pushed and pulled as a whole (the model card is optional, the metrics too).
TOKENIZER_FILES = (CONFIG_NAME, WEIGHTS_NAME, "README.md", METRICS_NAME)
# Where a quest / quest_vqbet checkpoint (and so a policy pushed by lerobot-train) keeps its tokenizer.
POLICY_TOKENIZER_FOLDER = "tokenizer"
# Bump when a saved tokenizer's config or weight layout changes; `from_pretrained` refuses other versions.
FORMAT_VERSION = 1


@dataclass
class ActionTokenizerConfig(draccus.ChoiceRegistry, abc.ABC):
    """Shape of the chunks a tokenizer reads; subclasses add their architecture."""

    # Actions per chunk the tokenizer encodes.
    chunk_size: int = 32
    # Action dimension; left unset, the policy fills it in from the dataset's `action` feature.
    action_dim: int | None = None
    # How raw actions are normalised before encoding (and after decoding); filled from the training dataset's
    # statistics. None: actions are used as they are.
    normalization: ActionNormalization | None = None

    @property
    def type(self) -> str:
        return self.get_choice_name(self.__class__)

    @classmethod
    def default_choice_name(cls) -> str:
        """`--policy.tokenizer.<field>=...` without `--policy.tokenizer.type` means QueST's FSQ tokenizer."""
        return "fsq"

    def validate(self) -> None:
        """Raise ValueError naming the bad field. Called when a tokenizer is built (draccus would hide the
        message of an error raised while parsing)."""
        if self.chunk_size < 1:
            raise ValueError(f"tokenizer.chunk_size must be positive, got {self.chunk_size}")
        if self.normalization is not None:
            self.normalization.validate("tokenizer.normalization")


def full_precision(tensor: Tensor) -> torch.autocast:
    """Autocast off around a quantiser (feed it `.float()` inputs): in bf16/fp16, rounding to an FSQ level or
    picking the nearest codebook vector would choose other codes than in fp32, and EMA sums would lose bits."""
    return torch.autocast(device_type=tensor.device.type, enabled=False)


class ActionTokenizer(nn.Module, abc.ABC):
    """Base class: `encode`, `decode`, `compute_loss`, sizes, and save/load/push of config + safetensors.

    `config_class` is set by `register_tokenizer`."""

    config_class: ClassVar[type[ActionTokenizerConfig]]

    def __init__(self, config: ActionTokenizerConfig):
        super().__init__()
        if config.action_dim is None:
            raise ValueError("tokenizer.action_dim is unset: build the tokenizer with the dataset's action dimension")
        config.validate()
        self.config = config

    @property
    def chunk_size(self) -> int:
        return self.config.chunk_size

    @property
    def action_dim(self) -> int:
        return self.config.action_dim

    @property
    @abc.abstractmethod
    def codebook_size(self) -> int:
        """Number of distinct values a single code takes."""

    @property
    @abc.abstractmethod
    def tokens_per_chunk(self) -> int:
        """Length of the flat code sequence for one chunk."""

    @property
    def token_steps(self) -> list[int]:
        """First action step each code of the flat sequence summarises (codes follow the chunk in order)."""
        return [i * self.chunk_size // self.tokens_per_chunk for i in range(self.tokens_per_chunk)]

    @property
    def token_layers(self) -> list[int]:
        """Quantiser depth of each code (0 = primary); all 0 for single-layer quantisers."""
        return [0] * self.tokens_per_chunk

    def encode(self, actions: Tensor) -> Tensor:
        """Raw actions (B, chunk_size, action_dim) -> codes (B, tokens_per_chunk) long."""
        return self.quantize_latents(self._latents(actions))[1].long()

    def decode(self, codes: Tensor, n_steps: int | None = None) -> Tensor:
        """Codes (B, tokens_per_chunk) long -> raw actions (B, chunk_size, action_dim), float32 also under autocast
        (environments and lerobot-eval take float32 actions).

        With `n_steps`, only the first n_steps actions (B, n_steps, action_dim), from only the first
        `prefix_codes(n_steps)` codes (more are accepted and ignored): exactly the prefix of the full decoding.
        """
        latents = self.codes_to_latents(self.codes_to_decode(codes, n_steps))
        return self.unnormalize(self.decode_latents(latents, n_steps).float())

    def quantized(self, actions: Tensor) -> Tensor:
        """Raw actions -> the quantised vectors (B, n, dim) the decoder reads (for inspection plots)."""
        return self.quantize_latents(self._latents(actions))[0]

    def _latents(self, actions: Tensor) -> Tensor:
        """Raw actions (B, chunk_size, action_dim) -> encoder latents (B, n, dim), once they passed
        `check_actions`."""
        self.check_actions(actions)
        return self._encode_normalized(self.normalize(actions))

    @abc.abstractmethod
    def _encode_normalized(self, actions: Tensor) -> Tensor:
        """Normalised actions (B, chunk_size, action_dim) -> encoder latents (B, n, dim)."""

    @abc.abstractmethod
    def quantize_latents(self, latents: Tensor) -> tuple[Tensor, Tensor]:
        """Latents -> (quantised vectors (B, n, dim), codes (B, tokens_per_chunk)), in float32 also under
        autocast (`full_precision`); never moves a trained codebook."""

    @abc.abstractmethod
    def codes_to_latents(self, codes: Tensor) -> Tensor:
        """Leading codes, as checked by `codes_to_decode` -> their quantised vectors (B, n, dim), in float32."""

    @abc.abstractmethod
    def decode_latents(self, latents: Tensor, n_steps: int | None = None) -> Tensor:
        """Quantised vectors (B, n, dim) -> normalised actions (B, n_steps or chunk_size, action_dim); a prefix
        of `n_steps` needs only the vectors of the first `prefix_codes(n_steps)` codes."""

    @abc.abstractmethod
    def fine_tunable_decoder(self) -> nn.Module:
        """The decoder layers that few-shot fine-tuning may train (QueST, paper Eq. 7); the rest of the
        tokenizer, its quantiser included, stays frozen."""

    def prefix_codes(self, n_steps: int) -> int:
        """How many leading codes the first `n_steps` decoded actions depend on; a policy that executes only
        those actions needs to predict no more codes than this."""
        if not 1 <= n_steps <= self.chunk_size:
            raise ValueError(f"n_steps must be between 1 and the chunk size {self.chunk_size}, got {n_steps}")
        return self.tokens_per_chunk

    def codes_to_decode(self, codes: Tensor, n_steps: int | None) -> Tensor:
        """The leading codes `decode(codes, n_steps)` reads, after checking they are there."""
        needed = self.tokens_per_chunk if n_steps is None else self.prefix_codes(n_steps)
        if codes.dim() != 2 or codes.shape[1] < needed or (n_steps is None and codes.shape[1] != needed):
            prefix = "" if n_steps is None else f" (or longer) for the first {n_steps} actions"
            raise ValueError(f"{self.config.type} tokenizer decodes codes of shape (B, {needed}){prefix}, "
                             f"got {tuple(codes.shape)}")
        codes = codes[:, :needed]
        if codes.is_floating_point() or codes.is_complex() or codes.dtype == torch.bool:
            raise ValueError(f"{self.config.type} tokenizer decodes integer codes, got a {codes.dtype} tensor")
        if codes.numel():
            low, high = int(codes.min()), int(codes.max())
            if low < 0 or high >= self.codebook_size:
                raise ValueError(f"{self.config.type} tokenizer: codes must lie in [0, {self.codebook_size}) "
                                 f"(its codebook size), got values in [{low}, {high}]")
        return codes

    @abc.abstractmethod
    def compute_loss(self, actions: Tensor, action_is_pad: Tensor | None = None) -> tuple[Tensor, dict[str, float]]:
        """Stage-1 loss on raw action chunks, measured in normalised units; padded steps (True in
        `action_is_pad`) do not count."""

    def normalize(self, actions: Tensor) -> Tensor:
        norm = self.config.normalization
        return actions if norm is None else norm.normalize(actions)

    def unnormalize(self, actions: Tensor) -> Tensor:
        norm = self.config.normalization
        return actions if norm is None else norm.unnormalize(actions)

    def check_actions(self, actions: Tensor) -> None:
        """Shape (B, chunk_size, action_dim) and finite values: a NaN or inf would quantise to garbage codes."""
        expected = (self.chunk_size, self.action_dim)
        if actions.dim() != 3 or tuple(actions.shape[1:]) != expected:
            raise ValueError(f"tokenizer expects actions of shape (B, {expected[0]}, {expected[1]}), "
                             f"got {tuple(actions.shape)}")
        finite = torch.isfinite(actions)
        if not finite.all():
            b, t, d = (int(i) for i in (~finite).nonzero()[0])
            raise ValueError(f"{self.config.type} tokenizer: the actions contain NaN or inf values (first at "
                             f"chunk {b}, step {t}, action[{d}] = {actions[b, t, d].item()})")

    # ---- persistence ------------------------------------------------------------------------------

    def save_pretrained(self, save_directory: str | Path, model_card: str | None = None) -> None:
        """Write `config.json` (with type and format version), `model.safetensors` and an optional README.md."""
        save_directory = Path(save_directory)
        save_directory.mkdir(parents=True, exist_ok=True)
        config = {"type": self.config.type, "format_version": FORMAT_VERSION,
                  **draccus.encode(self.config)}
        (save_directory / CONFIG_NAME).write_text(json.dumps(config, indent=2))
        save_model(self, str(save_directory / WEIGHTS_NAME))
        if model_card is not None:
            (save_directory / "README.md").write_text(model_card)

    @classmethod
    def from_pretrained(cls, name_or_path: str | Path, revision: str | None = None) -> ActionTokenizer:
        """Load from a directory written by `save_pretrained` or from the Hugging Face Hub: `namespace/name` (a
        tokenizer repo, or a quest / quest_vqbet policy repo, whose `tokenizer/` is read) or
        `namespace/name/folder` (a tokenizer in a folder of any repo), at `revision` (branch or commit).

        Refused, naming the path: a missing folder (a path that is not a Hub id is never looked up there), a
        policy checkpoint instead of a tokenizer, another format version, an unreadable `model.safetensors`,
        and weights that are not finite.
        """
        directory = _tokenizer_directory(name_or_path, revision)
        config_file = directory / CONFIG_NAME
        if not config_file.is_file():
            raise FileNotFoundError(f"no tokenizer {CONFIG_NAME} in {directory}")
        raw = _read_config(config_file)
        if _is_policy_config(raw):
            nested = directory / POLICY_TOKENIZER_FOLDER / CONFIG_NAME
            hint = (f"; its tokenizer is in {nested.parent} (pass that folder)" if nested.is_file()
                    else "; pass the tokenizer/ folder inside a checkpoint's pretrained_model/")
            raise ValueError(f"{directory} is a {raw.get('type', 'policy')!r} policy checkpoint, not an action "
                             f"tokenizer{hint}")
        version = raw.pop("format_version", None)
        if version != FORMAT_VERSION:
            raise ValueError(f"{config_file}: tokenizer format version {version!r} is not supported by this "
                             f"lerobot_quest (which reads version {FORMAT_VERSION})")
        type_name = raw.pop("type", None)
        try:
            config_cls = ActionTokenizerConfig.get_choice_class(type_name)
        except KeyError as err:
            known = sorted(ActionTokenizerConfig.get_known_choices())
            raise ValueError(f"{config_file}: unknown tokenizer type {type_name!r} (known: {known})") from err
        try:
            config = draccus.decode(config_cls, raw)
        except Exception as err:  # draccus raises its own DecodingError and TypeErrors for bad fields
            raise ValueError(f"{config_file}: cannot read the {type_name} tokenizer config ({err})") from err
        try:
            tokenizer = make_tokenizer(config)
        except ValueError as err:
            raise ValueError(f"{config_file}: {err}") from err
        load_weights(tokenizer, directory / WEIGHTS_NAME, "tokenizer weights")
        check_finite_weights(tokenizer, directory / WEIGHTS_NAME)
        return tokenizer.eval()

    def push_to_hub(self, repo_id: str, private: bool | None = None, token: str | bool | None = None,
                    commit_message: str = "Upload action tokenizer", model_card: str | None = None) -> str:
        """Save to a temporary folder and upload it (`upload_tokenizer_folder`); returns the repo id."""
        with tempfile.TemporaryDirectory() as tmp:
            self.save_pretrained(tmp, model_card)
            return upload_tokenizer_folder(tmp, repo_id, private, token, commit_message)


def upload_tokenizer_folder(folder: str | Path, repo_id: str, private: bool | None = None,
                            token: str | bool | None = None, commit_message: str = "Upload action tokenizer") -> str:
    """Create the Hub model repo if needed and upload a saved tokenizer folder as it is (model card and metrics
    included), in one commit; files the Hub already holds unchanged are not sent again, and an upload that
    changes nothing makes no commit. Returns the repo id (with the namespace the Hub gave it)."""
    from huggingface_hub import HfApi

    api = HfApi(token=token)
    repo = api.create_repo(repo_id, private=private, exist_ok=True)
    api.upload_folder(repo_id=repo.repo_id, folder_path=folder, commit_message=commit_message,
                      allow_patterns=list(TOKENIZER_FILES))
    return repo.repo_id


_TOKENIZER_CLASSES: dict[type[ActionTokenizerConfig], type[ActionTokenizer]] = {}


def register_tokenizer(name: str, config_cls: type[ActionTokenizerConfig]):
    """Class decorator, the one registration of a tokenizer: its config class becomes the draccus choice `name`
    (`--policy.tokenizer.type=name`, the `type` of a saved config) and `make_tokenizer` builds it."""

    def wrap(tokenizer_cls: type[ActionTokenizer]) -> type[ActionTokenizer]:
        ActionTokenizerConfig.register_subclass(name)(config_cls)
        tokenizer_cls.config_class = config_cls
        _TOKENIZER_CLASSES[config_cls] = tokenizer_cls
        return tokenizer_cls

    return wrap


def make_tokenizer(config: ActionTokenizerConfig) -> ActionTokenizer:
    return _TOKENIZER_CLASSES[type(config)](config)


def codebook_usage(codes: Tensor, codebook_size: int) -> float:
    """Fraction of the codebook that appears in `codes`."""
    return torch.unique(codes).numel() / codebook_size


# A Hugging Face Hub repo id, `name` or `namespace/name`, optionally followed by a folder in the repo
# (`namespace/name/folder/...`); no leading dot or slash.
_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*(/[A-Za-z0-9][\w.-]*)*$")


def _read_config(config_file: Path) -> dict:
    """A saved config.json as a dict, refused with a sentence naming the file when it is not one."""
    try:
        raw = json.loads(config_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{config_file}: not a readable tokenizer config ({err})") from err
    if not isinstance(raw, dict):
        raise ValueError(f"{config_file}: not a tokenizer config (a JSON object was expected)")
    return raw


def _is_policy_config(raw: dict) -> bool:
    """A LeRobot policy's config.json (it has features and no tokenizer format version)."""
    return "format_version" not in raw and ("input_features" in raw or "output_features" in raw)


def _tokenizer_directory(name_or_path: str | Path, revision: str | None) -> Path:
    """The local folder of a tokenizer: `name_or_path` itself, or its Hub snapshot when it is a Hub id."""
    directory = Path(name_or_path).expanduser()
    if directory.is_dir():
        return directory
    if directory.exists():
        raise NotADirectoryError(f"tokenizer path {directory} is a file; pass the folder holding {CONFIG_NAME} "
                                 f"and {WEIGHTS_NAME}")
    text = str(name_or_path)
    if not _HUB_ID.match(text) or ".." in text:
        raise FileNotFoundError(f"no such tokenizer folder: {directory}")
    return _hub_tokenizer_directory(text, revision)


def _hub_tokenizer_directory(hub_id: str, revision: str | None) -> Path:
    """Fetch a tokenizer's files from the Hub and no others (a policy's weights are never downloaded).

    `namespace/name/folder` reads `folder` of any repo. `namespace/name` reads the repo's root, or the
    `tokenizer/` folder of a quest / quest_vqbet policy pushed by lerobot-train. The files all come from one
    commit (the first fetch pins it); offline, what the cache holds is used.
    """
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import RepositoryNotFoundError

    parts = hub_id.split("/")
    repo_id, folder = "/".join(parts[:2]), "/".join(parts[2:]) or None

    def fetch(folder: str, names: tuple[str, ...], revision: str | None) -> Path:
        prefix = f"{folder}/" if folder else ""
        try:
            return Path(snapshot_download(repo_id, revision=revision, allow_patterns=[prefix + n for n in names]))
        except Exception as err:  # offline and not cached, unknown repo or revision, no access, ...
            reason = ("no such repo, or a private one that needs a token with access (HF_TOKEN, `hf auth login`)"
                      if isinstance(err, RepositoryNotFoundError) else err)
            raise FileNotFoundError(f"no such tokenizer folder: {hub_id}, and {hub_id!r} could not be fetched from "
                                    f"the Hugging Face Hub ({type(err).__name__}: {reason})") from err

    if folder is None:
        snapshot = fetch(POLICY_TOKENIZER_FOLDER, TOKENIZER_FILES, revision)
        if (snapshot / POLICY_TOKENIZER_FOLDER / CONFIG_NAME).is_file():
            return snapshot / POLICY_TOKENIZER_FOLDER
        folder, revision = "", snapshot.name  # snapshots are named by their commit
    snapshot = fetch(folder, (CONFIG_NAME,), revision)
    config_file = snapshot / folder / CONFIG_NAME
    if not config_file.is_file() or _is_policy_config(_read_config(config_file)):
        where = f"in its folder {folder}/" if folder else f"at its root or in {POLICY_TOKENIZER_FOLDER}/"
        raise FileNotFoundError(
            f"the Hub repo {repo_id!r} holds no action tokenizer {where}: pass `{repo_id}` for a tokenizer repo "
            f"(pushed by `lerobot-quest-tokenizer train --push_to_hub=true` or `push_to_hub`) or a quest / quest_vqbet "
            f"policy pushed by lerobot-train (its {POLICY_TOKENIZER_FOLDER}/ folder is read), or `{repo_id}/<folder>` "
            f"for a tokenizer in a folder of any repo")
    return fetch(folder, TOKENIZER_FILES, snapshot.name) / folder


def load_weights(module: nn.Module, path: str | Path, what: str, strict: bool = True,
                 device: str = "cpu") -> tuple[list[str], list[str]]:
    """`safetensors.torch.load_model`, with a missing, empty, truncated or damaged file (and weights of another
    architecture) reported as a sentence naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return load_model(module, str(path), strict=strict, device=device)
    except SafetensorError as err:
        size = path.stat().st_size
        raise ValueError(f"{path}: cannot read the {what} ({size} bytes; the file is empty, truncated or "
                         f"damaged: {err})") from err
    except RuntimeError as err:  # missing / unexpected / mis-shaped tensors
        raise ValueError(f"{path}: the {what} do not fit this model ({err})") from err


def check_finite_weights(module: nn.Module, path: str | Path) -> None:
    """Refuse weights with NaN or inf (they would make every output NaN), naming the first tensor."""
    for name, tensor in module.state_dict().items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            bad = int((~torch.isfinite(tensor)).sum())
            raise ValueError(f"{path}: weight {name!r} holds {bad} NaN or inf value(s) of {tensor.numel()}; the "
                             f"weights are broken (retrain, or load an earlier checkpoint)")
