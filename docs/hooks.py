"""MkDocs hooks: configuration.md generated from the config dataclasses, and a check that the API pages cover the package.

`configuration.md` is written at build time from `sosrl.experiments.config` (the sections' dataclasses, the
systems' parameter classes, the filters' constructors, the barrier manager's fields, the algorithm presets
and the recipes), so it lists every key with its type and default as the code has them. A key's
description is what the docstrings say about it: the `name: text` entry of the class (or of the class the
key is passed to), else the sentences that name it in backticks, else the comment on its line.

Every module of `src/sosrl` (but an empty `__init__.py`) must appear in a `::: sosrl.module` directive on a page of docs/api/; a module
that does not is a warning, which `mkdocs build --strict` turns into an error.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import json
import re
import tokenize
import typing
from pathlib import Path

from mkdocs.plugins import get_plugin_logger
from mkdocs.structure.files import File

log = get_plugin_logger("sosrl-docs")

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "sosrl"
CONFIG_PAGE = "configuration.md"


# -- the API pages cover the package ---------------------------------------------------------------------
def package_modules() -> list[str]:
    """Dotted names of every module of the package with something to document (packages by their own name;
    an empty `__init__.py` has nothing)."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if not path.read_text().strip():
            continue
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts[-1] == "__main__":
            continue
        out.append(".".join(parts))
    return out


def documented_modules(api_dir: Path) -> set[str]:
    found = set()
    for page in api_dir.glob("*.md"):
        found.update(re.findall(r"^:::\s*(sosrl[\w.]*)", page.read_text(), flags=re.M))
    return found


# -- descriptions from docstrings ------------------------------------------------------------------------
_SENTENCE_END = re.compile(r"(?<=[^.][.])\s+(?=[A-Z`(\"])")


def _prose(doc: str | None) -> list[str]:
    """The docstring's paragraphs as single lines, without indented code blocks and headings."""
    if not doc:
        return []
    paragraphs, current = [], []
    for line in inspect.cleandoc(doc).splitlines():
        stripped = line.strip()
        if not stripped or stripped.startswith(("#", ">>>", "|")) or (line.startswith("    ") and not current):
            if current:
                paragraphs.append(" ".join(current))
                current = []
            continue
        if line.startswith("      ") and not re.match(r"\s+[`\w, /]+:\s", line):  # a formula block
            continue
        if re.match(r"\s+[`\w, /()]+:\s", line) and current:  # a new entry of an indented `name: text` list
            paragraphs.append(" ".join(current))
            current = []
        current.append(stripped)
    if current:
        paragraphs.append(" ".join(current))
    return paragraphs


def _label_names(label: str) -> list[str]:
    label = re.sub(r"\((?:initial)\)", "", label)
    return [n.strip(" `") for n in re.split(r",|/", label) if n.strip(" `")]


_LABEL = re.compile(r"(?:^|(?<=[\s;.(]))((?:`?\w+`?(?:\s*\(initial\))?\s*(?:,|/)\s*)*`?\w+`?):\s")


def _labelled(paragraph: str, key: str, known: set[str]) -> str | None:
    """The `key: text` entry of a paragraph: from the label to the next label of a known key or the sentence end."""
    matches = [m for m in _LABEL.finditer(paragraph) if set(_label_names(m.group(1))) <= known]
    for i, m in enumerate(matches):
        if key not in _label_names(m.group(1)):
            continue
        end = matches[i + 1].start() if i + 1 < len(matches) else len(paragraph)
        text = paragraph[m.end() : end].strip().rstrip(";").strip()
        sentence = _SENTENCE_END.split(text, maxsplit=1)[0]
        others = [n for n in _label_names(m.group(1)) if n != key]
        prefix = "" if not others else "With " + ", ".join(f"`{n}`" for n in others) + ": "
        return prefix + sentence
    return None


def _mentions(paragraph: str, key: str, prefix: str = "") -> list[str]:
    """Sentences of a paragraph that name `key` in backticks (or, for names with an underscore, as a word),
    alone or with its section's prefix (`env.key`)."""
    name = rf"(?:{re.escape(prefix)})?{re.escape(key)}"
    pattern = rf"`{name}`" if "_" not in key else rf"(?<![\w.]){name}(?![\w])"
    return [s for s in _SENTENCE_END.split(paragraph) if re.search(pattern, s)]


def describe(key: str, sources: list[str | None], comment: str | None, known: set[str], prefix: str = "") -> str:
    """What the docstrings say about `key` (see the module docstring), with the line's comment after it."""
    text = None
    for doc in sources:
        for para in _prose(doc):
            text = _labelled(para, key, known)
            if text:
                break
        if text:
            break
    if not text:
        for doc in sources:
            found = [s for para in _prose(doc) for s in _mentions(para, key, prefix)]
            if found:
                text = " ".join(dict.fromkeys(found[:2]))
                break
    parts = [p.strip() for p in (text, comment) if p and p.strip()]
    if len(parts) == 2:
        words = re.findall(r"\w+", parts[1].lower())
        seen = set(re.findall(r"\w+", parts[0].lower()))
        if sum(w in seen for w in words) >= 0.6 * len(words):
            parts = parts[:1]  # the comment mostly repeats the docstring
    return " ".join(_sentence(p) for p in parts)


def _sentence(text: str) -> str:
    """Capitalised (unless it starts with code) and ending in a full stop."""
    if re.match(r"[a-z]+(?=[\s,;:(-]|$)", text):  # a plain word, not a name such as v_des or a_nom
        text = text[0].upper() + text[1:]
    return text if text.endswith(".") else text + "."


def field_comments(cls) -> dict[str, str]:
    """Comments of a class's fields: the `#` comment on the field's line, or the `#:` comment right above it."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    pending = None
    lines = source.splitlines()
    comments = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string
    for i, line in enumerate(lines, start=1):
        m = re.match(r"\s{4}(\w+)\s*:\s*[^=]+(=|$)", line)
        stripped = line.strip()
        if stripped.startswith("#:"):
            pending = (pending + " " if pending else "") + stripped[2:].strip()
            continue
        if m and not stripped.startswith(("def ", "@", "#")):
            name = m.group(1)
            inline = comments.get(i)
            text = inline.lstrip("#").strip() if inline and not stripped.startswith("#") else None
            chosen = text or pending
            if chosen:
                out[name] = chosen
        pending = None
    return out


def class_doc(cls) -> str:
    """The class's own docstring ("" for a dataclass without one: its generated signature is no description)."""
    doc = cls.__doc__ or ""
    return "" if doc.startswith(f"{cls.__name__}(") else doc


# -- rendering -------------------------------------------------------------------------------------------
def type_name(tp) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        return " or ".join(type_name(a) for a in args)
    if origin is tuple:
        return f"list of {type_name(args[0])}" if args else "list"
    if origin in (list,):
        return f"list of {type_name(args[0])}" if args else "list"
    if origin is dict or tp is dict:
        return "mapping"
    if tp is bool:
        return "true / false"
    if tp is object:
        return "any"
    if isinstance(tp, type):
        return {"str": "string", "int": "integer", "float": "number"}.get(tp.__name__, tp.__name__)
    return str(tp).replace("typing.", "")


def yaml_value(v) -> str:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return "(section)"
    if isinstance(v, tuple):
        v = list(v)
    return json.dumps(v).replace("NaN", ".nan") if v is not None else "null"


def key_entry(key: str, tp: str, default, description: str) -> list[str]:
    head = f"`{key}` · {tp} · default `{yaml_value(default)}`" if tp else f"`{key}` · default `{yaml_value(default)}`"
    return [head, f":   {description or 'Not described in the docstrings.'}", ""]


def dataclass_entries(cls, prefix: str, sources: list, skip=()) -> list[str]:
    hints = typing.get_type_hints(cls)
    comments = field_comments(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    lines = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        desc = describe(f.name, [class_doc(cls), *sources], comments.get(f.name), known, prefix)
        lines += key_entry(f"{prefix}{f.name}", type_name(hints.get(f.name, object)), default, desc)
    return lines


def signature_entries(func, prefix: str, sources: list, skip=("self", "system", "model")) -> list[str]:
    lines = []
    params = [p for p in inspect.signature(func).parameters.values() if p.name not in skip]
    known = {p.name for p in params}
    for p in params:
        ann = p.annotation
        names = {"float": "number", "int": "integer", "str": "string", "bool": "true / false", "None": "null"}
        tp = (
            ""
            if ann is inspect.Parameter.empty
            else " or ".join(names.get(t.strip(), t.strip()) for t in str(ann).split("|"))
        )
        default = None if p.default is inspect.Parameter.empty else p.default
        lines += key_entry(f"{prefix}{p.name}", tp, default, describe(p.name, sources, None, known, prefix))
    return lines


def configuration_page() -> str:
    """The markdown of configuration.md, from the code as it is."""
    from sosrl import compensator as compensator_module
    from sosrl.barriers import manager as manager_module
    from sosrl.barriers import planes_manager as planes_module
    from sosrl.barriers.manager import BarrierManager
    from sosrl.barriers.planes_manager import PlanesManager
    from sosrl.barriers.synthesis.config import SynthesisConfig
    from sosrl.experiments import config as C
    from sosrl.experiments.runner import EpisodeUpdater
    from sosrl.filters import FILTERS
    from sosrl.models import gp as gp_module
    from sosrl.models import learned as learned_module
    from sosrl.models.gp import GpResidualModel
    from sosrl.models.learned import LearnedModel
    from sosrl.systems import SYSTEMS

    out = [
        "# Configuration",
        "",
        "<!-- generated by docs/hooks.py from sosrl.experiments.config at build time: edit the docstrings, not this page -->",
        "",
        "Every run is configured by one tree of keys, written to the run's `config.yaml`. "
        "Keys are strict: an unknown key, a wrong type or a value out of range is an error that names the key "
        "and what is allowed, raised before any work starts. A key equals the constructor argument it feeds.",
        "",
        "A run's configuration is resolved in this order, each layer overriding the one before "
        "(`sosrl.experiments.config.make_config`):",
        "",
        "1. the defaults below;",
        f"2. the recipe (`--recipe NAME`, default `{C.DEFAULT_RECIPE}`; [Recipes](#recipes));",
        "3. the algorithm's preset ([Algorithm presets](#algorithm-presets));",
        "4. the system's own settings ([System settings](#system-settings));",
        "5. a YAML file (`--config FILE`, nested sections as below);",
        "6. `--set key=value` overrides (dotted keys, values parsed as YAML scalars or lists; "
        "`ALGO:key=value` in `sosrl reproduce` and grids applies to one algorithm).",
        "",
        "```yaml",
        "# a file for --config: any subset of the keys below",
        "episodes: 100",
        "agent: {noise_sigma: 0.2}",
        "model: {k_delta: 2.0}",
        "filter: {gamma: 0.2}",
        "```",
        "",
        "```bash",
        "sosrl train --algo ddpg-qp --out runs/qp --set model.k_delta=2 --set filter.gamma_b=0.4",
        "```",
        "",
        "Each entry below reads: key · type · default, then what the docstrings say about it.",
        "",
        "## Top level",
        "",
        inspect.cleandoc(class_doc(C.RunConfig)).split("\n\n")[0],
        "",
        "The defaults shown are the dataclasses' own. Every command names the algorithm, and "
        f"`make_config` resolves the recipe to `{C.DEFAULT_RECIPE}` unless `--recipe` names another.",
        "",
    ]
    sections = ("env", "agent", "model", "compensator", "filter", "barrier")
    out += dataclass_entries(C.RunConfig, "", [], skip=sections)
    out += [
        "## `env`: the system's parameters",
        "",
        "The `env` section holds the parameters of the run's system (`env_id`, or `--system NAME`); "
        "each system has its own keys.",
        "",
    ]
    default_first = sorted(SYSTEMS.values(), key=lambda spec: spec.env_id != C.DEFAULT_ENV_ID)
    for spec in default_first:
        cls = spec.cls.params_class
        out += [
            f"### {spec.name} (`{spec.env_id}`)",
            "",
            inspect.cleandoc(class_doc(cls)).split("\n\n")[0] + f" See [the {spec.name} page](systems/{spec.name}.md).",
            "",
        ]
        out += dataclass_entries(cls, "env.", [inspect.getmodule(spec.cls).__doc__])
    out += ["## `agent`: the learner", ""]
    out += dataclass_entries(C.AgentConfig, "agent.", [inspect.getmodule(C).__doc__])
    out += ["## `model`: the learned model of the unknown term", ""]
    out += dataclass_entries(
        C.ModelConfig,
        "model.",
        [LearnedModel.__doc__, learned_module.__doc__, GpResidualModel.__doc__, gp_module.__doc__],
    )
    out += ["## `compensator`: the learned correction", ""]
    out += dataclass_entries(C.CompensatorConfig, "compensator.", [compensator_module.__doc__])
    out += [
        "## `filter`: the safety filter",
        "",
        "`filter.kind` chooses the filter (" + ", ".join(f"`{k}`" for k in sorted(FILTERS)) + "); the other "
        "keys are the chosen filter's constructor arguments. The algorithm presets set the kind: "
        + ", ".join(f"{a} `{C.PRESETS[a]['filter']['kind']}`" for a in C.ALGOS)
        + ".",
        "",
    ]
    for kind in sorted(FILTERS):
        cls = FILTERS[kind]
        out += [f"### `filter.kind: {kind}` ({cls.__name__})", ""]
        entries = signature_entries(cls.__init__, "filter.", [cls.__doc__, inspect.getmodule(cls).__doc__])
        out += entries or ["No further keys.", ""]
    out += [
        "## `barrier`: barrier re-synthesis between episodes",
        "",
        "Used by the SOS filter (`ddpg-sosp`): the runner's schedule keys and the arguments of "
        "`sosrl.barriers.manager.BarrierManager`. The defaults here are the manager's; the `ddpg-sosp` "
        "preset sets its own ([Algorithm presets](#algorithm-presets)).",
        "",
    ]
    runner_defaults = {
        "resynthesize": False,
        "resynthesize_at": [],
        "warm_start": None,
        "method": "sos",
        "excite_every": 0,
        "excite_until": None,
    }
    runner_types = {
        "resynthesize": "true / false",
        "resynthesize_at": "list of integer",
        "warm_start": "string or null",
        "method": "sos / planes",
        "excite_every": "integer",
        "excite_until": "integer or null",
    }
    sources = [
        EpisodeUpdater.__doc__,
        BarrierManager.__doc__,
        manager_module.__doc__,
        SynthesisConfig.__doc__,
        PlanesManager.__doc__,
        planes_module.__doc__,
    ]
    known = set(C.BARRIER_KEYS)
    for key in sorted(C.BARRIER_RUNNER_KEYS):
        desc = describe(key, sources, None, known, "barrier.")
        out += key_entry(f"barrier.{key}", runner_types[key], runner_defaults[key], desc)
    hints = typing.get_type_hints(BarrierManager)
    comments = {**field_comments(SynthesisConfig), **field_comments(BarrierManager)}
    for f in dataclasses.fields(BarrierManager):
        if f.name not in C.BARRIER_MANAGER_KEYS:
            continue
        desc = describe(f.name, sources, comments.get(f.name), known, "barrier.")
        out += key_entry(f"barrier.{f.name}", type_name(hints[f.name]), f.default, desc)
    shared = {f.name for f in dataclasses.fields(BarrierManager)}
    planes_hints = typing.get_type_hints(PlanesManager)
    planes_sources = [PlanesManager.__doc__, planes_module.__doc__]
    for f in dataclasses.fields(PlanesManager):
        if f.name in C.BARRIER_MANAGER_KEYS and f.name not in shared:  # the planes manager's own keys
            desc = describe(f.name, planes_sources, field_comments(PlanesManager).get(f.name), known, "barrier.")
            out += key_entry(f"barrier.{f.name}", type_name(planes_hints[f.name]), f.default, desc)
    out += ["## Algorithm presets", "", "What each algorithm sets on top of the defaults and the recipe.", ""]
    for algo in C.ALGOS:
        out += [f"### `{algo}`", "", *_yaml_block(C.PRESETS[algo])]
    out += ["## Recipes", ""]
    out += [
        f"A recipe is a named set of agent settings applied alike to every algorithm of a run (`--recipe NAME`); "
        f"the default is `{C.DEFAULT_RECIPE}`. `paper` is the paper's DDPG exactly, the defaults above.",
        "",
    ]
    for name, settings in C.RECIPES.items():
        out += [f"### `{name}`", "", _sentence(C.RECIPE_NOTES.get(name, "")), ""]
        if settings:
            out += _yaml_block(settings)
    out += [
        "## System settings",
        "",
        "Keys a system sets for an algorithm after the algorithm's preset (its `preset_overrides`).",
        "",
    ]
    for spec in SYSTEMS.values():
        for algo in C.ALGOS:
            over = spec.cls.preset_overrides(algo)
            if over:
                out += [f"### {spec.name}, `{algo}`", "", *_yaml_block(over)]
    return "\n".join(out)


def _yaml_block(settings: dict) -> list[str]:
    """Dotted settings as one `key: value` line each, in a YAML code block."""
    return ["```yaml", *(f"{k}: {yaml_value(v)}" for k, v in _flat(settings).items()), "```", ""]


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and "." not in k:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# -- hooks -----------------------------------------------------------------------------------------------
def on_files(files, config):
    files.append(File.generated(config, CONFIG_PAGE, content=configuration_page()))
    return files


def on_pre_build(config):
    missing = sorted(set(package_modules()) - documented_modules(Path(config["docs_dir"]) / "api"))
    for name in missing:
        log.warning("module %s is on no API page (add '::: %s' to a page of docs/api/)", name, name)
