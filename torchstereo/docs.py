"""``python -m torchstereo.docs``: the configuration reference, generated from the configs.

Every file of ``conf/`` opens with a comment that says what it is, and documents each of its
keys where it sets it: the key's inline comment says what it means, and a continuation comment
line directly below it holds its unit and allowed values (those the constructors and
``torchstereo.engine.checks`` enforce)::

    std: 1.0                 # standard deviation σ of the noise
                             #   unit: data units; allowed: number > 0

A continuation line is a comment-only line right below the key (or below its previous
continuation line) whose ``#`` stands at or right of the column of the key's own comment. Those
that come first carry the rest of a long meaning; the one that starts with ``unit:`` or
``allowed:`` begins the annotation, ``unit: …; allowed: …``, either part left out when empty,
and the lines below it continue the annotation. The run-level keys of config.yaml
(``n_images``, ``seed``, …) take their unit and allowed values, and their meaning where they
declare one, from :class:`torchstereo.settings.RunSettings` (:func:`setting_docs`): the file
gives them only a comment. From these and the files' defaults this module writes
``docs/config.md`` and the lists of the command line's ``--help``
(``conf/hydra/help/torchstereo.yaml``, through the ``torchstereo_help`` resolver).

``python -m torchstereo.docs`` rewrites docs/config.md; ``--check`` exits 1 when it is out of
date, or when a key of a config has no meaning or no allowed values (:func:`undocumented_keys`).
"""

from __future__ import annotations

import argparse
import copy
import functools
import re
import sys
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from torchstereo.settings import setting_docs

#: The keys the command line's ``--help`` lists: those that README.md, docs/ and the experiment
#: files set most often besides the experiment and the groups (counted when this list was made:
#: n_images 6, render.beta 5, signal.amplitude 4, jackknife_blocks 4, background.path 4).
MOST_USED_KEYS = (
    "n_images",
    "render.beta",
    "signal.amplitude",
    "jackknife_blocks",
    "background.path",
)

#: The default shown for a key that every option of a global group sets itself.
PER_OPTION = "(each option's)"
_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w]*):(?P<rest>.*)$")
_COMMENT_LINE = re.compile(r"^(?P<indent> *)#(?P<body>.*)$")
_ANNOTATION = ("unit:", "allowed:")


@dataclass(frozen=True)
class KeyDoc:
    """One documented key: its name, default, meaning, unit and allowed values."""

    key: str
    default: Any
    meaning: str
    unit: str
    allowed: str


def conf_root():
    """The installed configs (``conf/`` of a checkout)."""
    from torchstereo.config import conf_files

    return conf_files()


def leading_comment(text: str) -> str:
    """The comment block a config file opens with, without ``@package`` lines, as one line."""
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        body = line[1:].strip()
        if not body.startswith("@package"):
            lines.append(body)
    return " ".join(" ".join(lines).split())


def summary(text: str, width: int = 76) -> str:
    """The first sentence of ``text`` in at most ``width`` characters: if it is longer, the
    part before its first colon (when that says enough), else shortened at a word."""
    first = re.split(r"(?<=[.])\s+(?=[A-Z`])", text, maxsplit=1)[0].rstrip(".")
    head = first.split(": ", 1)[0]
    if len(first) > width and len(head) >= 25:
        first = head
    return textwrap.shorten(first, width=width, placeholder=" …")


def parse_annotation(text: str) -> tuple[str, str]:
    """``(unit, allowed)`` of an annotation ``unit: …; allowed: …`` (either part may be absent;
    a unit may itself hold ``;``, as ``degrees; display scale``)."""
    text = " ".join(text.split())
    if text.startswith("unit:"):
        unit, _, allowed = text.removeprefix("unit:").partition("; allowed:")
        return unit.strip(), allowed.strip()
    if text.startswith("allowed:"):
        return "", text.removeprefix("allowed:").strip()
    raise ValueError(f"an annotation starts with 'unit:' or 'allowed:', got {text!r}")


def key_comments(text: str) -> dict[str, tuple[str, str, str]]:
    """``{dotted key: (meaning, unit, allowed)}`` of the commented keys of a YAML file, read from
    each key's inline comment and its continuation lines (the module docstring says how).
    Block mappings only: list items and their keys are not followed."""
    docs: dict[str, tuple[str, str, str]] = {}
    stack: list[tuple[int, str]] = []
    lines = text.splitlines()
    for number, line in enumerate(lines):
        match = _KEY_LINE.match(line)
        if match is None:
            continue
        indent, key, rest = len(match["indent"]), match["key"], match["rest"]
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = ".".join([*(name for _, name in stack), key])
        value, _, comment = rest.partition("#")
        if not value.strip():
            stack.append((indent, key))
        if not comment.strip() or "'" in value or '"' in value:
            continue
        column = len(line) - len(rest) + len(value)  # where the key's own `#` stands
        meaning, annotation = [], []
        for body in [comment, *_continuation(lines[number + 1 :], column)]:
            body = body.strip()
            if annotation or body.startswith(_ANNOTATION):
                annotation.append(body)
            else:
                meaning.append(body)
        unit, allowed = parse_annotation(" ".join(annotation)) if annotation else ("", "")
        docs[path] = (" ".join(" ".join(meaning).split()), unit, allowed)
    return docs


def _continuation(lines: list[str], column: int) -> Iterator[str]:
    """The bodies of the comment-only lines at the head of ``lines`` whose ``#`` stands at or
    right of ``column``."""
    for line in lines:
        match = _COMMENT_LINE.match(line)
        if match is None or len(match["indent"]) < column:
            return
        yield match["body"]


def inline_comments(text: str) -> dict[str, str]:
    """``{dotted key: its meaning}``: the inline comment with its continuation lines, without
    the unit and allowed values (:func:`key_comments`)."""
    return {key: meaning for key, (meaning, _, _) in key_comments(text).items() if meaning}


def flatten(node: dict, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` of a nested mapping; lists and empty mappings are values."""
    for key, value in node.items():
        if isinstance(value, dict) and value:
            yield from flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _yaml(text: str) -> dict:
    """The content of a YAML text, unresolved (a copy: parsed once per text)."""
    return copy.deepcopy(_parsed(text))


@functools.cache
def _parsed(text: str) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.create(text), resolve=False) or {}


def _file_keys(text: str, group: str | None) -> Iterator[tuple[str, str, Any]]:
    """``(name, key in the file, default)`` of every key of one config file (``group``: None
    for config.yaml, whose ``defaults`` and ``hydra`` sections are Hydra's; ``observer``: a
    global file, whose own keys are those of its ``observer`` node)."""
    content = _yaml(text)
    content.pop("defaults", None)
    if group is None:
        content.pop("hydra", None)
    if group == "observer":
        for key, default in flatten({"observer": content.get("observer") or {}}):
            yield key, key, default
        return
    for key, default in flatten(content):
        yield (key if group is None else f"{group}.{key}"), key, default


def documented_keys(text: str, group: str | None) -> list[KeyDoc]:
    """Every key of one config file with its documentation: the file's comments, and for a run
    setting of config.yaml the declaration in torchstereo.settings."""
    comments = key_comments(text)
    declared = setting_docs() if group is None else {}
    docs = []
    for name, key, default in _file_keys(text, group):
        meaning, unit, allowed = comments.get(key, ("", "", ""))
        if name in declared:
            doc, unit, allowed = declared[name]
            meaning = doc or meaning
        docs.append(KeyDoc(name, default, meaning, unit, allowed))
    return docs


def experiment_keys(option: str) -> list[KeyDoc]:
    """The keys of the nodes an experiment file defines for itself (``images.*`` of
    experiment=user_images): mappings that are neither a config group, ``observer`` nor a
    key of config.yaml (``sweep``)."""
    if option in (None, "None", "null"):
        return []
    path = conf_root() / "experiment" / f"{option}.yaml"
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    content = _yaml(text)
    groups = {group for group, _ in group_options()} | {"observer", "hydra", "defaults"}
    groups |= set(_yaml((conf_root() / "config.yaml").read_text(encoding="utf-8")))  # sweep
    own = {k for k, v in content.items() if isinstance(v, dict) and k not in groups}
    comments = key_comments(text)
    return [
        KeyDoc(key, default, *comments.get(key, ("", "", "")))
        for key, default in flatten({k: content[k] for k in sorted(own)})
    ]


def all_key_docs() -> list[tuple[str, KeyDoc]]:
    """``(file, documentation)`` of every key that a config file defines: config.yaml, every
    option of a group, the ``observer`` node of the observer files and the experiments' own
    nodes. ``file`` is the file's path under ``conf/``."""
    root = conf_root()
    out = [("config.yaml", d) for d in documented_keys(_read("config.yaml"), None)]
    for group, option in group_options():
        name = f"{group}/{option}.yaml"
        if group == "experiment":
            out += [(name, doc) for doc in experiment_keys(option)]
        else:
            out += [(name, doc) for doc in documented_keys(_read(name, root), group)]
    return out


def _read(name: str, root: Path | None = None) -> str:
    return ((root or conf_root()) / name).read_text(encoding="utf-8")


def undocumented_keys() -> list[str]:
    """Keys of the configs without a meaning or without allowed values, as ``file: key``."""
    return sorted(
        {f"{file}: {doc.key}" for file, doc in all_key_docs() if not (doc.meaning and doc.allowed)}
    )


def group_options() -> list[tuple[str, str]]:
    """``(group, option)`` of every config file of a group (hydra/ aside), sorted."""
    root = conf_root()
    found = []
    for folder in root.iterdir():
        if folder.is_dir() and folder.name not in ("hydra", "__pycache__"):
            found += [
                (folder.name, f.name.removesuffix(".yaml"))
                for f in folder.iterdir()
                if f.name.endswith(".yaml")
            ]
    return sorted(found)


def defaults() -> dict[str, str | None]:
    """The option each group takes by default (config.yaml's defaults list)."""
    chosen: dict[str, str | None] = {}
    for entry in _yaml((conf_root() / "config.yaml").read_text(encoding="utf-8"))["defaults"]:
        if isinstance(entry, dict):
            for group, option in entry.items():
                if "/" not in group and not group.startswith("override"):
                    chosen[group] = option
    return chosen


def describe(group: str, option: str) -> str:
    return leading_comment((conf_root() / group / f"{option}.yaml").read_text(encoding="utf-8"))


def settings(group: str, option: str) -> list[str]:
    """What a global file (an experiment, an observer) selects and sets, as overrides."""
    content = _yaml((conf_root() / group / f"{option}.yaml").read_text(encoding="utf-8"))
    out = []
    for entry in content.pop("defaults", None) or []:
        if isinstance(entry, dict):
            for key, value in entry.items():
                out.append(f"{key.removeprefix('override ').lstrip('/')}={value}")
    sweep = content.get("hydra", {}).get("sweeper", {}).get("params", {})
    content.pop("hydra", None)
    out += [f"{key}={_value(value)}" for key, value in flatten(content)]
    out += [f"-m {key}={value}" for key, value in sweep.items()]
    return out


def _value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict) and "_target_" in value:  # a node: its class and settings
        settings = ", ".join(f"{k}={_value(v)}" for k, v in value.items() if k != "_target_")
        return f"{str(value['_target_']).rsplit('.', 1)[-1]}({settings})"
    return str(value)


# ---------------------------------------------------------------------------- the help text
def help_text(part: str, root: Any = None) -> str:
    """The generated parts of ``--help``: ``experiments``, ``groups`` or ``keys`` (with
    ``root``, the composed configuration, for the current choices and values)."""
    if part == "experiments":
        names = [option for group, option in group_options() if group == "experiment"]
        width = max(map(len, names))
        lines = [f"  {n:<{width}}  {summary(describe('experiment', n))}" for n in names]
    elif part == "groups":
        choices = root.hydra.runtime.choices if root is not None else defaults()
        options: dict[str, list[str]] = {}
        for group, option in group_options():
            if group != "experiment":
                options.setdefault(group, []).append(option)
        width = max(map(len, options))
        lines = []
        for group, names in options.items():
            chosen = str(choices.get(group))
            marked = [f"[{n}]" if n == chosen else n for n in names]
            if chosen not in names:
                marked.insert(0, f"[{_value(choices.get(group))}]")
            lines.append(f"  {group:<{width}}  {', '.join(marked)}")
    elif part == "keys":
        lines = []
        experiment = str(root.hydra.runtime.choices.get("experiment")) if root else None
        own = experiment_keys(experiment) if experiment else []
        for doc in own:  # the experiment's own keys first: they are what it reads
            value = _select(root, doc.key) if root is not None else doc.default
            value = "???" if value is None and doc.default == "???" else value  # required
            unit = f"{doc.unit}; " if doc.unit else ""
            lines += [f"  {doc.key}={_value(value)}  {doc.meaning}"]
            lines += [f"      {unit}allowed: {doc.allowed}"] if doc.allowed else []
        for key in MOST_USED_KEYS:
            if own and not _reads(root, key):
                continue  # a key of a stage this experiment does not use (render=given)
            doc, option = _key_doc(key)
            value = _select(root, key) if root is not None else doc.default
            setting = (
                f"{key}={_value(value)}"
                if value is not None or option is None
                else (f"{key}  (with {key.split('.')[0]}={option})")
            )
            unit = f"{doc.unit}; " if doc.unit else ""
            lines += [f"  {setting}  {doc.meaning}", f"      {unit}allowed: {doc.allowed}"]
    else:
        raise ValueError(f"part must be 'experiments', 'groups' or 'keys', got {part!r}")
    return "\n".join(lines).replace("$", "$$")  # Hydra fills the template with string.Template


def _reads(root: Any, key: str) -> bool:
    """Whether the composed configuration has ``key`` (a top-level key, or a key of a group
    whose chosen option defines it, or of a group with no option chosen yet)."""
    from omegaconf import OmegaConf

    group = key.split(".", 1)[0]
    if "." not in key or OmegaConf.select(root, group, default=None) is None:
        return True
    return OmegaConf.select(root, key, default="<absent>", throw_on_missing=False) != "<absent>"


def _select(root: Any, key: str) -> Any:
    from omegaconf import OmegaConf

    value = OmegaConf.select(root, key, default=None, throw_on_missing=False)
    return (
        None
        if value == "???"
        else OmegaConf.to_object(value)
        if OmegaConf.is_config(value)
        else value
    )


def _key_doc(key: str) -> tuple[KeyDoc, str | None]:
    """The documentation of ``key`` and the group option that defines it (``None`` for a
    top-level key); the group's default option first."""
    group = key.split(".", 1)[0]
    if "." not in key:
        text = (conf_root() / "config.yaml").read_text(encoding="utf-8")
        return next(d for d in documented_keys(text, None) if d.key == key), None
    options = [o for g, o in group_options() if g == group]
    default = defaults().get(group)
    for option in sorted(options, key=lambda o: o != default):
        text = (conf_root() / group / f"{option}.yaml").read_text(encoding="utf-8")
        for doc in documented_keys(text, group):
            if doc.key == key:
                return doc, option
    raise KeyError(f"no config file defines {key}")


def register_help_resolver() -> None:
    """``${torchstereo_help:experiments}``, ``…:groups`` and ``…:keys`` in the help template
    (``conf/hydra/help/torchstereo.yaml``)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("torchstereo_help"):
        OmegaConf.register_new_resolver(
            "torchstereo_help", lambda part, *, _root_: help_text(part, _root_)
        )


# ---------------------------------------------------------------------------- docs/config.md
def _cell(value: Any) -> str:
    text = value if isinstance(value, str) else _value(value)
    return text.replace("|", "\\|") or "–"


def _table(docs: list[KeyDoc]) -> list[str]:
    if not docs:
        return ["No keys of its own.", ""]
    rows = ["| key | default | meaning | unit | allowed |", "|---|---|---|---|---|"]
    for doc in docs:
        default = PER_OPTION if doc.default == PER_OPTION else f"`{_value(doc.default)}`"
        cells = (f"`{doc.key}`", default, doc.meaning, doc.unit, doc.allowed)
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return [*rows, ""]


def config_markdown() -> str:
    """The text of docs/config.md."""
    root = conf_root()
    out = [
        "# Configuration reference",
        "",
        "Generated by `python -m torchstereo.docs` from the files of `conf/` (each file's",
        "opening comment, its keys, their defaults and comments: each key's meaning, unit and",
        "allowed values) and the run settings of `torchstereo/settings.py`; do not edit by hand",
        "(a test fails when this page is out of date). Set a key on the command line",
        "(`python -m torchstereo render.beta=10`), choose a group's option with `group=option`",
        "(`background=lumpy`), or pass the same overrides to `torchstereo.compose([...])`.",
        "`python -m torchstereo --cfg job` prints the composed configuration.",
        "",
        "## Run settings (`config.yaml`)",
        "",
        *_table(documented_keys((root / "config.yaml").read_text(encoding="utf-8"), None)),
    ]
    chosen = defaults()
    by_group: dict[str, list[str]] = {}
    for group, option in group_options():
        by_group.setdefault(group, []).append(option)
    order = [g for g in chosen if g in by_group] + sorted(set(by_group) - set(chosen))
    for group in order:
        default = chosen.get(group)
        out += [f"## `{group}`", ""]
        out += [f"Choose with `{group}=NAME`; default: `{_value(default)}`.", ""]
        if group == "observer":  # global files: their own keys, set by every option
            own: dict[str, KeyDoc] = {}  # each key as the first option documents it
            for option in by_group[group]:
                for doc in documented_keys(_read(f"{group}/{option}.yaml", root), group):
                    own.setdefault(doc.key, replace(doc, default=PER_OPTION))
            out += _table(list(own.values()))
        for option in by_group[group]:
            out += [f"### `{group}={option}`", "", describe(group, option), ""]
            if group in ("experiment", "observer"):
                own = experiment_keys(option) if group == "experiment" else []
                nodes = {doc.key.split(".", 1)[0] for doc in own}
                sets = [s for s in settings(group, option) if s.split("=")[0].split(".")[0]
                        not in nodes]  # fmt: skip
                out += ["Sets: " + ", ".join(f"`{s}`" for s in sets) + ".", ""]
                if own:
                    out += [f"Its own keys ({', '.join(f'`{n}.*`' for n in sorted(nodes))}):", ""]
                    out += _table(own)
                continue
            text = (root / group / f"{option}.yaml").read_text(encoding="utf-8")
            out += _table(documented_keys(text, group))
    return "\n".join(out).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchstereo.docs",
        description="Write the configuration reference docs/config.md from the configs.",
    )
    parser.add_argument("--output", type=Path, default=Path("docs/config.md"), help="the file")
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is out of date")
    options = parser.parse_args(argv)
    missing = undocumented_keys()
    if missing:
        print(f"keys without a meaning or allowed values in conf/: {missing}", file=sys.stderr)
        return 1
    text = config_markdown()
    if options.check:
        current = options.output.read_text(encoding="utf-8") if options.output.exists() else ""
        if current != text:
            print(
                f"{options.output} is out of date: run python -m torchstereo.docs", file=sys.stderr
            )
            return 1
        return 0
    options.output.write_text(text, encoding="utf-8")
    print(f"wrote {options.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
