"""`python -m jbtd3.run --help`: a reference of every key, generated from
`config.Config` at runtime, so there is no second list to keep in sync.

Per key: its type, its default (as resolved for the default env and algo), the
presets that change it per env, arch or algo (read from config.ENV_PRESETS,
ARCHS, ALGO_SETTINGS), its allowed values (ENVS, ALGOS, ARCHS, the `not in`
tuples of config.validate, its sign constraint) and its docstring from
config.py's source (the string under each field, read with `ast`).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap

from jbtd3 import config

HEADER = """usage: python -m jbtd3.run [key=value ...]
  e.g. python -m jbtd3.run env=hopper seeds=10
       python -m jbtd3.run env=walker2d algo=td3 total_steps=200000 out=runs/w
       python -m jbtd3.run resume=runs/w                      # continue a stopped run
       python -m jbtd3.run resume=runs/w total_steps=400000   # train it longer
With resume= only {resume_keys} may be given.
Bad input: one line on stderr, exit status 2.

Keys: type = default for env={env} algo={algo} [presets per env, arch, algo] {{allowed}}"""


def _source_tree(obj) -> ast.Module:
    """The parsed source of a class or function of config (Config, validate)."""
    return ast.parse(textwrap.dedent(inspect.getsource(obj)))


def field_docs() -> dict[str, str]:
    """{field: its docstring as one line}, from the class body's source."""
    tree = _source_tree(config.Config)
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def field_types() -> dict[str, str]:
    """{field: its annotation as written, without `| None` (filled by presets)}."""
    tree = _source_tree(config.Config)
    return {n.target.id: ast.unparse(n.annotation).replace(" | None", "")
            for n in tree.body[0].body if isinstance(n, ast.AnnAssign)}


@functools.cache  # validate's source, walked once per process (not per key)
def validated_choices() -> dict[str, tuple]:
    """{field: allowed values} from `cfg.<field> not in (<constants>)` in validate."""
    tree = _source_tree(config.validate)
    out = {}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Compare) and len(node.ops) == 1
                and isinstance(node.ops[0], ast.NotIn) and isinstance(node.left, ast.Attribute)
                and isinstance(node.comparators[0], ast.Tuple)):
            try:
                out[node.left.attr] = ast.literal_eval(node.comparators[0])
            except ValueError:
                continue
    return out


@functools.cache  # validate's source, walked once per process (not per key)
def validated_ranges() -> dict[str, str]:
    """{field: "[0.0, 1.0]"-style interval} from `not a <= cfg.<field> <= b` in validate."""
    tree = _source_tree(config.validate)
    out = {}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Compare) and len(node.ops) == 2
                and isinstance(node.left, ast.Constant)
                and isinstance(node.comparators[0], ast.Attribute)
                and isinstance(node.comparators[1], ast.Constant)
                and all(isinstance(op, (ast.Lt, ast.LtE)) for op in node.ops)):
            lo = "[" if isinstance(node.ops[0], ast.LtE) else "("
            hi = "]" if isinstance(node.ops[1], ast.LtE) else ")"
            out[node.comparators[0].attr] = (f"{lo}{node.left.value}, "
                                             f"{node.comparators[1].value}{hi}")
    return out


_NEGATED = {ast.Lt: ">=", ast.LtE: ">", ast.Gt: "<=", ast.GtE: "<"}


@functools.cache  # validate's source, walked once per process (not per key)
def validated_relations() -> dict[str, str]:
    """{field: ">= other"} from `if cfg.<field> < cfg.<other>: raise ...` in
    validate (another key on the right; the constraint shown is the negation)."""
    tree = _source_tree(config.validate)
    keys = {f.name for f in dataclasses.fields(config.Config)}
    out = {}
    for node in ast.walk(tree):
        test = getattr(node, "test", None)
        if (isinstance(node, ast.If) and isinstance(test, ast.Compare) and len(test.ops) == 1
                and type(test.ops[0]) in _NEGATED
                and all(isinstance(x, ast.Attribute) and x.attr in keys
                        for x in (test.left, test.comparators[0]))
                and any(isinstance(x, ast.Raise) for x in node.body)):
            out[test.left.attr] = f"{_NEGATED[type(test.ops[0])]} {test.comparators[0].attr}"
    return out


def allowed(name: str, kind: str) -> str:
    """The allowed values or constraint of a key, '' if none is known."""
    choices = {"env": (*config.ENVS, "module:factory"), "algo": config.ALGOS,
               "arch": tuple(config.ARCHS), **validated_choices()}
    if name in choices:
        return "{" + ", ".join(map(str, choices[name])) + "}"
    ranges = validated_ranges()
    if name in ranges:
        return "{" + ranges[name] + "}"
    if kind == "bool":
        return "{true, false}"
    sign = ("> 0" if name in getattr(config, "_POSITIVE", ()) else
            ">= 0" if name in getattr(config, "_NONNEG", ()) else "")
    relation = validated_relations().get(name, "")
    if relation.startswith(">") and sign:  # e.g. >= batch_size, itself > 0
        sign = ""
    both = ", ".join(x for x in (sign, relation) if x)
    return "{" + both + "}" if both else ""


def show(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    if isinstance(value, str):
        return value or '""'
    return f"{value:,}" if isinstance(value, int) and abs(value) >= 10_000 else str(value)


def presets(name: str) -> str:
    """Where an env, arch or algo preset sets the key: 'env: humanoid 5; ...'."""
    parts = []
    for label, table in (("env", config.ENV_PRESETS), ("arch", config.ARCHS),
                         ("algo", getattr(config, "ALGO_SETTINGS", {}))):
        hits = [f"{k} {show(v[name])}" for k, v in table.items()
                if isinstance(v, dict) and name in v]
        if hits:
            parts.append(f"{label}: " + ", ".join(hits))
    return "; ".join(parts)


def help_text(width: int = 100) -> str:
    """The whole --help text."""
    docs, types = field_docs(), field_types()
    try:
        defaults = dataclasses.asdict(config.resolve({}))
    except config.ConfigError:  # never with the shipped defaults
        defaults = {f.name: f.default for f in dataclasses.fields(config.Config)}
    lines = [HEADER.format(resume_keys=", ".join(config.RESUME_KEYS), env=config.Config.env,
                           algo=config.Config.algo), ""]
    for f in dataclasses.fields(config.Config):
        kind = types.get(f.name, "")
        head = f"  {f.name}: {kind} = {show(defaults.get(f.name, f.default))}"
        extra = presets(f.name)
        if extra:
            head += f"  [{extra}]"
        choices = allowed(f.name, kind)
        if choices:
            head += f"  {choices}"
        if f.name in config.INTERNAL:
            head += "  (set by algo; not a key)"
        lines.append(head)
        lines += textwrap.wrap(docs.get(f.name, ""), width, initial_indent=" " * 6,
                               subsequent_indent=" " * 6)
    return "\n".join(lines)
