"""Docs that cannot rot: every command the docs show parses with the real parsers, every link between them resolves.

Commands: each shell command in a fenced block (untagged, bash, sh, shell, console) of README.md, BENCHMARKS.md
and docs/**/*.md that runs lerobot-train, lerobot-eval, lerobot-rollout or a lerobot-quest-* CLI (also as
`python -m <its module>`, or after a launcher: `torchrun ... $(which lerobot-train) ...`), once `\\` continuations,
`#` comments, `VAR=value` prefixes, `&&` / `;` / `|` chains, output redirections and bare `...` ("more flags") are
taken off; and, as fragments, each inline code span of prose that starts with one of those CLIs.

Checked, without running, loading or downloading anything (an unknown CLI, flag or choice fails, naming the file,
the line the flag is on and the flag):

- Flag names, always. A `--flag` must be an option of the parser the CLI builds for the command's choices: for
  LeRobot's draccus CLIs, the parser LeRobot's own scoped `--help` builds (`parser._register_scoped_actions`) for
  the types the command picks with `--x.type=` or with the `type:` of an `--x="include file.yaml"` preset (a
  `--x.type=` must be a registered choice); for ours, the same for their draccus config (per sub-command /
  format), and lerobot-quest-libero-setup's argparse parser. Plugins are registered as LeRobot's CLIs do
  (`register_third_party_plugins`). Where a full command names no type, the field's default is used; where the
  type is a placeholder (`--env.type=<env>`), or a fragment names none, a flag passes if any registered type of
  that field has it. With `--x.path=<checkpoint or Hub id>` (not on disk here), `--x.<field>` overrides must be
  fields of one of this plugin's policy types (quest, quest_vqbet) or of a registered type whose name the path
  contains (`diffusion` in `lerobot/diffusion_pusht`). A placeholder flag name (`--policy.<field>=...`) is skipped.
- A full parse of each complete command (not a fragment, no `...`, no placeholder value left, no `--config_path`
  file to resume from, and for lerobot-rollout no `--policy.path`, which its config loads while it is built):
  draccus decodes the arguments as the CLI does after LeRobot's `parser.wrap` has taken off the `.path` fields and
  the plugin-discovery args: value types, choice names, required fields, the include presets (read from the
  repo's configs/), and what the configs check while they are built (`__post_init__`).

Not checked: the values of `--x.path` overrides (the checkpoint's config is not here, and its defaults are not the
class's); that the files, datasets, checkpoints or Hub repos a command names exist; what runs after parsing
(`TrainPipelineConfig.validate()`, the policies' `validate_features()` such as quest_vqbet's `n_action_steps` /
`temporal_ensemble` rule, the envs' `obs_type` choices); the values of fragments and of commands with a
placeholder; flags written alone in prose; other programs' flags (torchrun, accelerate, python -m
lerobot.async_inference.robot_client).

Links: every relative Markdown link and image (inline or reference-style, outside code) in those files must name
an existing file or folder, and a `#fragment` must be a heading's GitHub slug (or an HTML id/name) of that file.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import io
import re
import shlex
import sys
import types
import typing
from collections.abc import Callable, Iterator
from pathlib import Path

import draccus
import pytest
import yaml
from draccus.wrappers import DataclassWrapper
from draccus.wrappers import docstring as draccus_docstring
from draccus.wrappers.suppressing_argparse import SuppressingArgumentParser
from lerobot.configs import parser as lerobot_parser
from lerobot.utils.import_utils import register_third_party_plugins

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted(p for p in [ROOT / "README.md", ROOT / "BENCHMARKS.md", *(ROOT / "docs").rglob("*.md")] if p.is_file())
SHELL_TAGS = {"", "bash", "sh", "shell", "console", "zsh"}
# `python -m <module>` spellings of the CLIs checked.
MODULES = {"lerobot.scripts.lerobot_train": "lerobot-train", "lerobot.scripts.lerobot_eval": "lerobot-eval",
           "lerobot.scripts.lerobot_rollout": "lerobot-rollout", "lerobot_quest.policy_server":
           "lerobot-quest-policy-server", "lerobot_quest.data.generate": "lerobot-quest-generate",
           "lerobot_quest.tokenizers.cli": "lerobot-quest-tokenizer", "lerobot_quest.data.convert":
           "lerobot-quest-convert", "lerobot_quest.envs.libero_setup": "lerobot-quest-libero-setup"}
PROGRAM = re.compile(r"^(lerobot-(train|eval|rollout)|lerobot-quest-[\w-]+)$")
PLACEHOLDER = re.compile(r"<[^<>]*>|\.\.\.")
PLUGIN_POLICY_TYPES = ("quest", "quest_vqbet")


Problem = tuple[str, str]  # (the text to find the line by, e.g. the flag; "" for the command's first line, message)


@dataclasses.dataclass
class Command:
    file: Path
    source: list[tuple[int, str]]  # the (line number, text) lines the command is written on
    program: str
    args: list[str]  # a bare `...` (flags left out) is kept: it makes the command an abbreviation
    fragment: bool = False  # written in prose (an inline code span): its flag names are checked, not a full parse

    def line_of(self, text: str) -> int:
        """The line a flag (or other text) is on, counted from the line the program is named on."""
        first = next((i for i, (_, line) in enumerate(self.source) if self.program in line), 0)
        return next((n for n, line in self.source[first:] if text and text in line), self.source[first][0])


# ---- Markdown -----------------------------------------------------------------------------------------------------

FENCE = re.compile(r"^\s*(`{3,}|~{3,})\s*([\w+-]*)")


def fenced_blocks(text: str) -> Iterator[tuple[str, int, list[str]]]:
    """(info tag, line number of the block's first line, its lines) of every fenced code block."""
    lines = text.splitlines()
    index = 0
    while index < len(lines):
        match = FENCE.match(lines[index])
        index += 1
        if not match:
            continue
        fence, start, body = match.group(1), index + 1, []
        while index < len(lines) and not lines[index].strip().startswith(fence):
            body.append(lines[index])
            index += 1
        index += 1
        yield match.group(2).lower(), start, body


def logical_lines(start: int, body: list[str]) -> Iterator[list[tuple[int, str]]]:
    """The (line number, text) lines of each shell line, joined by `\\` continuations; a `$ ` prompt taken off."""
    pending: list[tuple[int, str]] = []
    for number, line in enumerate(body, start):
        if not pending:
            line = re.sub(r"^\s*\$ ", "", line)
        if line.rstrip().endswith("\\"):
            pending.append((number, line.rstrip()[:-1]))
            continue
        yield [*pending, (number, line)]
        pending = []
    if pending:
        yield pending


REDIRECT = re.compile(r"^(\d*|&)>>?(&\d+)?")


def split_commands(line: str) -> list[list[str]]:
    """The simple commands of a shell line: comments and output redirections dropped, `$(which X)` read as X, a
    `<placeholder with spaces>` kept as one word."""
    line = re.sub(r"\$\(\s*which\s+([\w.-]+)\s*\)", r"\1", line)
    line = re.sub(r"<[^<>\n]*>", lambda m: m.group(0).replace(" ", "_"), line)
    commands, current, skip = [], [], False
    for token in shlex.split(line, comments=True):
        if skip:
            skip = False
        elif REDIRECT.match(token):
            skip = REDIRECT.match(token).end() == len(token) and not token.endswith(("&1", "&2"))
        elif token in ("&&", "||", ";", "|", "&"):
            commands.append(current)
            current = []
        elif token.endswith(";"):
            commands.append([*current, token[:-1]])
            current = []
        else:
            current.append(token)
    return [c for c in [*commands, current] if c]


def as_command(tokens: list[str]) -> tuple[str, list[str]] | None:
    """(program, its args) where the tokens run a checked CLI, directly, as `python -m` or after a launcher."""
    for index, token in enumerate(tokens):
        if PROGRAM.match(Path(token).name):
            return Path(token).name, tokens[index + 1:]
        if token == "-m" and index + 1 < len(tokens) and tokens[index + 1] in MODULES:
            return MODULES[tokens[index + 1]], tokens[index + 2:]
    return None


def prose(text: str) -> list[str]:
    """The file's lines with the fenced blocks' lines (fences included) blanked."""
    lines = text.splitlines()
    for _, start, body in fenced_blocks(text):
        lines[start - 2:start + len(body)] = [""] * len(lines[start - 2:start + len(body)])
    return lines


CODE_SPAN = re.compile(r"(?<!`)(`+)(?!`)((?:(?!\n[ \t]*\n).)+?)(?<!`)\1(?!`)", re.DOTALL)


def code_spans(lines: list[str]) -> Iterator[tuple[int, str]]:
    """(line number, text) of each inline code span (one may wrap onto the next lines of its paragraph)."""
    text = "\n".join(lines)
    for match in CODE_SPAN.finditer(text):
        yield text.count("\n", 0, match.start()) + 1, match.group(2)


def doc_commands(path: Path) -> list[Command]:
    """The checked CLIs' commands in the fenced shell blocks, then those in inline code spans (as fragments)."""
    text = path.read_text(encoding="utf-8")
    commands = []
    for tag, start, body in fenced_blocks(text):
        for source in logical_lines(start, body) if tag in SHELL_TAGS else ():
            try:
                simple = split_commands(" ".join(line for _, line in source))
            except ValueError as error:  # an unbalanced quote
                raise ValueError(f"{shown(path)}:{source[0][0]}: {error}") from error
            commands += [Command(path, source, *found) for tokens in simple if (found := as_command(tokens))]
    for number, span in code_spans(prose(text)):
        try:
            simple = split_commands(span)
        except ValueError:  # not shell words: prose in code format, not a command
            continue
        commands += [Command(path, list(enumerate(span.splitlines(), number)), *as_command(tokens), fragment=True)
                     for tokens in simple if PROGRAM.match(tokens[0])]
    return commands


# ---- flags -------------------------------------------------------------------------------------------------------

def flag_values(args: list[str]) -> list[tuple[str, str | None]]:
    """(flag name without `--`, value) of each `--flag=value` / `--flag value` / `--flag`; positionals as ("", arg)."""
    pairs, index = [], 0
    while index < len(args):
        arg = args[index]
        index += 1
        if not arg.startswith("--"):
            pairs.append(("", arg))
            continue
        name, equals, value = arg[2:].partition("=")
        if not equals and index < len(args) and not args[index].startswith("--"):
            value, index = args[index], index + 1
        pairs.append((name, value if equals or value else None))
    return pairs


def has_placeholder(value: str | None) -> bool:
    return value is not None and bool(PLACEHOLDER.search(value))


def choice_fields(config_cls: type) -> dict[str, type]:
    """Dotted field -> its registry, for each draccus ChoiceRegistry field (nested ones inside plain dataclasses)."""
    out = {}

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for field in dataclasses.fields(cls):
            for kind in _members(hints.get(field.name)) if field.init else ():
                if isinstance(kind, type) and issubclass(kind, draccus.ChoiceRegistry):
                    out[prefix + field.name] = kind
                elif dataclasses.is_dataclass(kind):
                    walk(kind, f"{prefix}{field.name}.")

    walk(config_cls, "")
    return out


def _members(hint) -> tuple:
    """The types of a union (`X | None`), or the one type."""
    return typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)


@functools.cache
def scoped_options(config_cls: type, choices: tuple[tuple[str, str], ...]) -> frozenset[str]:
    """The option names (without `--`) of the parser LeRobot's scoped help builds for these `--x.type` choices."""
    parser = SuppressingArgumentParser(add_help=False)
    cli = [f"--{field}.type={name}" for field, name in choices]
    lerobot_parser._register_scoped_actions(DataclassWrapper(config_cls), parser, cli)
    return frozenset(option[2:] for option in parser._option_string_actions)


def include_type(value: str | None) -> str | None:
    """The `type:` of an `include <yaml>` preset value (draccus reads it relative to the working directory)."""
    if not value or not value.startswith("include "):
        return None
    preset = yaml.safe_load((ROOT / value[len("include "):]).read_text())
    return preset.get("type") if isinstance(preset, dict) else None


@dataclasses.dataclass
class DraccusCLI:
    """A draccus CLI: its config class, parsed directly or through LeRobot's `parser.wrap`."""

    config_cls: type
    wrapped: bool = False  # lerobot.configs.parser.wrap: `.path` fields, plugin discovery args, --config_path
    # The config decodes without its `--x.path` checkpoint (train, eval: it is loaded later, or left out); false
    # where `__post_init__` refuses to (rollout): a command with one is then checked by its flag names only.
    parses_without_path: bool = True

    def check(self, args: list[str], complete: bool = True) -> list[Problem]:
        if {"-h", "--help"} & set(args):
            return []
        elided = "..." in args
        args = [arg for arg in args if arg != "..."]
        pairs = flag_values(args)
        flags = [(name, value) for name, value in pairs if name and not has_placeholder(name)]  # `--policy.<field>`
        problems = [(value, f"unexpected argument {value!r}") for name, value in pairs if not name]
        path_fields = self.config_cls.__get_path_fields__() if hasattr(self.config_cls, "__get_path_fields__") else []
        paths = {f: value for f in path_fields for name, value in flags if name == f"{f}.path"}
        names_only = elided or not complete or (paths and not self.parses_without_path)
        registries = choice_fields(self.config_cls)
        chosen = {name.removesuffix(".type"): value for name, value in flags if name.endswith(".type")}
        chosen.update({name: preset for name, value in flags if name in registries and (preset := include_type(value))})
        if not complete:  # a fragment that names no type may mean any: e.g. `lerobot-train --policy.push_to_hub=true`
            chosen.update({f: "<any>" for f in registries if f not in chosen and f not in paths})
        for field, value in chosen.items():
            known = registries[field].get_known_choices() if field in registries else {}
            if known and value not in known and not has_placeholder(value):
                problems.append((f"--{field}.type", f"--{field}.type={value} is not a registered choice "
                                                    f"({', '.join(sorted(known))})"))
        options = self.options(registries, chosen, paths, [name for name, _ in flags])
        options |= {f"{field}.path" for field in path_fields}
        problems += [(f"--{name}", f"unknown flag --{name}") for name, _ in flags if name not in options
                     and not (self.wrapped and lerobot_parser.PLUGIN_DISCOVERY_SUFFIX in name)]
        if problems or names_only or "config_path" in dict(flags):  # a `--config_path` run's file is not here
            return problems
        return self.parse(args, path_fields)

    def options(self, registries: dict[str, type], chosen: dict[str, str | None], paths: dict[str, str],
                names: list[str]) -> set[str]:
        """The flags a parser for these choices takes: for a field whose type is a placeholder or comes from a
        `.path`, the union over its candidate types (the options below a field depend on its type alone, so only
        the fields the command has flags below are varied)."""
        fixed = {f: t for f, t in chosen.items()  # nested ones too (`--policy.tokenizer.type=rvq`)
                 if not has_placeholder(t) and (f not in registries or t in registries[f].get_known_choices())}
        variants = [fixed]
        for field, registry in registries.items():
            if not any(name.startswith(f"{field}.") for name in names):
                continue
            if field in paths:
                named = [t for t in registry.get_known_choices() if t in paths[field]]
                variants += [{**fixed, field: t} for t in (*PLUGIN_POLICY_TYPES, *named)]
            elif has_placeholder(chosen.get(field)):
                variants += [{**fixed, field: t} for t in registry.get_known_choices()]
        options = set().union(*(scoped_options(self.config_cls, tuple(sorted(v.items()))) for v in variants))
        return options | ({"config_path"} if self.wrapped else set())

    def parse(self, args: list[str], path_fields: list[str]) -> list[Problem]:
        """Decode for real, as `parser.wrap` would, unless a value left is a placeholder."""
        if self.wrapped:
            args = lerobot_parser.filter_path_args(path_fields, args)
            for key in lerobot_parser.parse_plugin_args(lerobot_parser.PLUGIN_DISCOVERY_SUFFIX, args):
                args = lerobot_parser.filter_arg(key, args)
        if any(has_placeholder(value) for _, value in flag_values(args)):
            return []
        return parse_errors(lambda: draccus.parse(self.config_cls, args=args), args)


def parse_errors(parse: Callable[[], object], args: list[str]) -> list[Problem]:
    """What a parse prints or raises, with sys.argv set to the args (LeRobot's configs re-read it)."""
    stderr = io.StringIO()
    saved = sys.argv
    sys.argv = ["doc-command", *args]
    try:
        with contextlib.redirect_stderr(stderr):
            parse()
    except SystemExit as error:
        printed = stderr.getvalue().strip().splitlines()
        return [("", printed[-1] if printed else f"exit {error.code}")]
    except Exception as error:  # noqa: BLE001  (a decoding or __post_init__ error is the finding)
        causes = [error]
        while causes[-1].__cause__ is not None:
            causes.append(causes[-1].__cause__)
        return [("", " <- ".join(f"{type(cause).__name__}: {cause}" for cause in reversed(causes)))]
    finally:
        sys.argv = saved
    return []


@dataclasses.dataclass
class SubcommandCLI:
    """One of our CLIs whose first argument picks a draccus config (a tokenizer command, a converter format)."""

    configs: Callable[[str], type | None]

    def check(self, args: list[str], complete: bool = True) -> list[Problem]:
        if not args or args[0].startswith("-"):
            return [] if not complete or {"-h", "--help"} & set(args) else [("", "no sub-command")]
        if has_placeholder(args[0]):
            return []  # `lerobot-quest-convert <format> ...`: no config to check the flags against
        config_cls = self.configs(args[0])
        if config_cls is None:
            return [(args[0], f"unknown sub-command {args[0]!r}")]
        return DraccusCLI(config_cls).check(args[1:], complete)


@dataclasses.dataclass
class ArgparseCLI:
    parser: Callable[[], argparse.ArgumentParser]

    def check(self, args: list[str], complete: bool = True) -> list[Problem]:
        parser = self.parser()
        flags = [arg.partition("=")[0] for arg in args if arg.startswith("-")]
        unknown = [(flag, f"unknown flag {flag}") for flag in flags if flag not in parser._option_string_actions]
        if unknown or not complete or any(has_placeholder(a) for a in args) or {"-h", "--help"} & set(args):
            return unknown
        return parse_errors(lambda: parser.parse_args(args), args)


def _tokenizer_config(name: str) -> type | None:
    from lerobot_quest.tokenizers.cli import COMMANDS

    return COMMANDS[name][0] if name in COMMANDS else None


def _convert_config(name: str) -> type | None:
    from lerobot_quest.data.convert import FORMATS, load_format

    return load_format(name)[0] if name in FORMATS else None


def checkers() -> dict[str, DraccusCLI | SubcommandCLI | ArgparseCLI]:
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.configs.eval import EvalPipelineConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.rollout import RolloutConfig
    from lerobot.scripts import lerobot_rollout  # noqa: F401  (registers the robots, cameras, teleops it offers)

    from lerobot_quest.data.generate import GenerateConfig
    from lerobot_quest.envs.libero_setup import arg_parser

    register_third_party_plugins()
    return {"lerobot-train": DraccusCLI(TrainPipelineConfig, wrapped=True),
            "lerobot-eval": DraccusCLI(EvalPipelineConfig, wrapped=True),
            "lerobot-rollout": DraccusCLI(RolloutConfig, wrapped=True, parses_without_path=False),
            "lerobot-quest-generate": DraccusCLI(GenerateConfig),
            "lerobot-quest-tokenizer": SubcommandCLI(_tokenizer_config),
            "lerobot-quest-convert": SubcommandCLI(_convert_config),
            "lerobot-quest-libero-setup": ArgparseCLI(arg_parser),
            "lerobot-quest-policy-server": DraccusCLI(PolicyServerConfig)}


def shown(path: Path) -> str:
    return str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)


@pytest.fixture(scope="module")
def check() -> Iterator[Callable[[Command], list[str]]]:
    """Command -> its problems as `file:line: program: message` (run from the repo root: presets' `include`
    paths are relative to it; offline, though nothing here reaches the Hub)."""
    table = checkers()

    def run(command: Command) -> list[str]:
        found = (table[command.program].check(command.args, complete=not command.fragment)
                 if command.program in table else [("", "no such CLI")])
        return [f"{shown(command.file)}:{command.line_of(text)}: {command.program}: {message}"
                for text, message in found]

    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(ROOT)
        patch.setenv("HF_HUB_OFFLINE", "1")
        # draccus re-reads a field's help comment from the class source for every parser it builds (most of the
        # time here); memoised, as its own commented-out lru_cache would. Parsing is unchanged.
        patch.setattr(draccus_docstring, "get_attribute_docstring",
                      functools.cache(draccus_docstring.get_attribute_docstring))
        yield run


def snippet_commands(text: str, tmp_path: Path) -> list[Command]:
    doc = tmp_path / "snippet.md"
    doc.write_text(text)
    return doc_commands(doc)


# ---- the docs' commands -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_command_in_the_docs_parses(doc, check):
    problems = [problem for command in doc_commands(doc) for problem in check(command)]
    assert not problems, "\n".join(problems)


def test_the_docs_show_the_commands_checked():
    """The extraction finds the commands (a parser change that finds none would pass every file vacuously)."""
    programs = {command.program for doc in DOCS for command in doc_commands(doc)}
    assert {"lerobot-train", "lerobot-eval", "lerobot-quest-generate"} <= programs


# ---- the checker itself -------------------------------------------------------------------------------------------

GOOD = """\
```bash
MUJOCO_GL=egl lerobot-train --policy.type=quest --policy.device=cpu --policy.tokenizer.type=rvq \\
    --policy.tokenizer.codebook_size=8 --dataset.repo_id=local/mw --env.type=metaworld_state   # a comment
torchrun --nproc_per_node 2 $(which lerobot-train) --policy="include configs/policy/quest_pusht.yaml" \\
  --dataset.repo_id=<user/dataset> ...
lerobot-eval --policy.path=outputs/quest/checkpoints/last/pretrained_model --policy.n_action_steps=4 \\
  --env.type=pusht --eval.n_episodes=10 2>&1 | tee eval.log && lerobot-quest-generate --env=maze --root=data/maze
lerobot-eval --policy.path=lerobot/diffusion_pusht --policy.num_inference_steps=10 --env.type=pusht
$ lerobot-quest-tokenizer train --dataset.repo_id=local/mw --tokenizer.type=rvq --tokenizer.codebook_size=8 > log.txt
```
"""


def test_good_commands_pass(check, tmp_path):
    commands = snippet_commands(GOOD, tmp_path)
    assert [(c.program, c.source[0][0]) for c in commands] == [
        ("lerobot-train", 2), ("lerobot-train", 4), ("lerobot-eval", 6), ("lerobot-quest-generate", 6),
        ("lerobot-eval", 8), ("lerobot-quest-tokenizer", 9)]
    assert [p for c in commands for p in check(c)] == []


@pytest.mark.parametrize(("line", "flag"), [
    ("lerobot-train --polcy.type=quest --dataset.repo_id=local/mw", "--polcy.type"),
    ("lerobot-train --policy.type=quest --policy.n_action_step=1 --dataset.repo_id=x", "--policy.n_action_step"),
    ("lerobot-train --policy.type=quest_vqbet --policy.fsq_levels=[5] --dataset.repo_id=x", "--policy.fsq_levels"),
    ("lerobot-train --policy=\"include configs/policy/quest_pusht.yaml\" --policy.temporal_ensemble=false "
     "--dataset.repo_id=<user/dataset>", "--policy.temporal_ensemble"),  # a quest_vqbet field; the preset is quest
    ("lerobot-eval --policy.path=outputs/x/pretrained_model --policy.n_action_step=8 --env.type=pusht",
     "--policy.n_action_step"),
    ("lerobot-eval --policy.path=... --env.type=pusht --env.obstype=pixels_agent_pos", "--env.obstype"),
    ("lerobot-eval --policy.path=... --env.type=<env> --eval.n_episode=5", "--eval.n_episode"),
    ("lerobot-quest-generate --env=pusht --episodes=3", "--episodes"),
    ("lerobot-quest-tokenizer train --dataset.repoid=local/mw", "--dataset.repoid"),
    ("lerobot-quest-convert pusht-zarr --inputs=x.zarr", "--inputs"),
    ("lerobot-quest-libero-setup --force", "--force"),
    ("lerobot-quest-policy-server --prot=8080", "--prot"),
])
def test_a_misspelt_flag_fails_naming_file_line_and_flag(check, tmp_path, line, flag):
    """The flag is on the block's third line (a first flag and a continuation before it)."""
    program, rest = line.split(" ", 1)
    commands = snippet_commands(f"Text.\n\n```bash\n# first\n{program} \\\n  {rest}\n```\n", tmp_path)
    assert check(commands[0]) == [f"{tmp_path / 'snippet.md'}:6: {program}: unknown flag {flag}"]


@pytest.mark.parametrize(("line", "expected"), [
    ("lerobot-train --policy.type=qest --dataset.repo_id=x ...", "--policy.type=qest is not a registered choice"),
    ("lerobot-train --policy.type=quest --steps=many --dataset.repo_id=x", "steps"),
    ("lerobot-train --policy.type=quest --policy.device=cpu", "Missing required field(s) `dataset`"),
    ("lerobot-eval --policy.path=... --env.type=pusht --eval.n_episodes=ten", "n_episodes"),
    ("lerobot-quest-tokenizer fit --dataset.repo_id=x", "unknown sub-command 'fit'"),
    ("lerobot-quest-frobnicate --x=1", "no such CLI"),
])
def test_a_wrong_value_choice_or_command_fails(check, tmp_path, line, expected):
    problems = [p for c in snippet_commands(f"```\n{line}\n```\n", tmp_path) for p in check(c)]
    assert len(problems) == 1 and expected in problems[0], problems


# ---- links --------------------------------------------------------------------------------------------------------

INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
HTML_ANCHOR = re.compile(r"<a\s[^>]*(?:name|id)=\"([^\"]+)\"", re.IGNORECASE)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: the rendered text lower-cased, punctuation but `-` and `_` dropped, spaces `-`."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text).replace("`", "").replace("*", "")
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


@functools.cache
def anchors(path: Path) -> set[str]:
    """The fragments a file's headings (numbered -1, -2, ... when repeated) and HTML anchors give."""
    seen: dict[str, int] = {}
    out = set()
    for line in prose(path.read_text(encoding="utf-8")):
        out |= set(HTML_ANCHOR.findall(line))
        heading = re.match(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        if heading:
            base = slug(heading.group(1))
            count = seen.get(base, 0)
            seen[base] = count + 1
            out.add(base if count == 0 else f"{base}-{count}")
    return out


def link_problems(doc: Path) -> list[str]:
    problems = []
    text = "\n".join(prose(doc.read_text(encoding="utf-8")))
    outside_code = CODE_SPAN.sub(lambda m: "\n" * m.group(0).count("\n"), text).splitlines()
    for number, line in enumerate(outside_code, 1):
        targets = INLINE_LINK.findall(line) + REFERENCE_LINK.findall(line)
        for target in targets:
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
                continue  # https:, mailto:, ...
            where = f"{shown(doc)}:{number}: link {target}"
            file_part, _, fragment = target.partition("#")
            linked = (doc.parent / file_part).resolve() if file_part else doc
            if not linked.exists():
                problems.append(f"{where}: no such file {shown(linked)}")
            elif fragment and linked.suffix == ".md" and fragment not in anchors(linked):
                problems.append(f"{where}: no heading #{fragment} in {linked.name}")
    return problems


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_link_between_the_docs_resolves(doc):
    problems = link_problems(doc)
    assert not problems, "\n".join(problems)


def test_a_broken_link_or_anchor_fails(tmp_path):
    (tmp_path / "other.md").write_text("# Other page\n\n## Train on `your` data (CPU)!\n\n## Train on `your` data (CPU)!\n")
    doc = tmp_path / "page.md"
    doc.write_text("# Page\n\n[ok](other.md#train-on-your-data-cpu) [ok](other.md#train-on-your-data-cpu-1)"
                   " [ok](#page) `[code](nope.md)`\n\n[gone](missing.md) [bad](other.md#train)\n\n"
                   "[ref]: other.md#nothing\n")
    assert link_problems(doc) == [f"{doc}:5: link missing.md: no such file {tmp_path / 'missing.md'}",
                                  f"{doc}:5: link other.md#train: no heading #train in other.md",
                                  f"{doc}:7: link other.md#nothing: no heading #nothing in other.md"]
