"""Policies by name. Each entry builds a fresh policy; options go to its constructor.

`POLICIES[name]` is a `PolicyEntry` (factory, description, forwards_to, source); it still
unpacks as the old `(factory, description, privileged)`. Privileged policies read the simulator's
ground truth (`attach(env)`) and so cannot be evaluated open loop from a log; the flag is the policy
class's own `privileged` attribute, read by `PolicyEntry.privileged`, never restated here.

Options: the factory's keyword parameters, and those of the constructors its `**options` reach
(`forwards_to`), with their type hints. Text values (`--policy-option sparsead:untrained=false`)
are parsed against those hints (`parse_policy_option`, `resolve_policy_options`); a key or value
that does not fit is a `PolicyOptionError` naming both. `describe_policy_options` gives the
resolved options of a run (defaults filled in, checkpoint files by content hash, the default
checkpoint included): a result's identity.
"""

from __future__ import annotations

import enum
import hashlib
import importlib
import importlib.metadata
import inspect
import math
import re
import types
import typing
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path, PurePath
from typing import Annotated, Any, Callable, Literal, Mapping, Union

from envs.policy import Policy

CHECKPOINT_DIR = Path(__file__).resolve().parents[2] / "sparsead" / "checkpoints"
SPARSEAD_CHECKPOINT = CHECKPOINT_DIR / "sparsead_small.safetensors"
SPARSEAD_RASTER_CHECKPOINT = CHECKPOINT_DIR / "sparsead_raster_small.safetensors"
EGO_MLP_CHECKPOINT = CHECKPOINT_DIR / "ego_mlp.safetensors"
REBUILD_HINT = "rebuild the shipped checkpoints with `bash bench/rebuild_checkpoints.sh`"

# An option naming a checkpoint file: it must exist, and runs are told apart by its content hash.
CHECKPOINT_FILE = "checkpoint file"
CheckpointFile = Annotated[Path, CHECKPOINT_FILE]
SparseADConfigName = Literal["tiny", "small", "base"]  # sparsead.config.CONFIGS (kept in step by a test)

# Degraded perception for the open-vs-closed comparison: token noise on at evaluation, much stronger
# than in training, and one agent in four dropped each frame.
# (`sparsead.tokens.TokenNoise` fields; the others keep the checkpoint's values)
DEGRADED_TOKEN_NOISE = dict(in_eval=True, position_std_m=1.0, heading_std_rad=0.15, velocity_std_mps=1.5,
                            agent_drop_prob=0.25, map_position_std_m=0.5, map_element_drop_prob=0.1)


def _expert(**options) -> Policy:
    from eval.policies.expert import ExpertPolicy

    return ExpertPolicy(**options)


def _constant_velocity(**options) -> Policy:
    from eval.policies.baselines import ConstantVelocityPolicy

    return ConstantVelocityPolicy(**options)


def _brake(**options) -> Policy:
    from eval.policies.baselines import BrakePolicy

    return BrakePolicy(**options)


def _checkpoint_path(checkpoint: str | Path | None, default: Path) -> Path:
    path = Path(checkpoint) if checkpoint else default
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} not found; {REBUILD_HINT}")
    return path


def _sparsead(checkpoint: CheckpointFile = SPARSEAD_CHECKPOINT, untrained: bool = False,
              config: SparseADConfigName = "small", seed: int = 0,
              expected_config: SparseADConfigName | None = None, **options) -> Policy:
    """The shipped `small` checkpoint by default; `untrained=True` for a random model of `config`
    (from `seed`); `expected_config` refuses a checkpoint of another config."""
    from sparsead.policy import SparseADPolicy

    if untrained:
        return SparseADPolicy.untrained(config, seed=seed, **options)
    return SparseADPolicy.from_checkpoint(_checkpoint_path(checkpoint, SPARSEAD_CHECKPOINT),
                                          expected_config=expected_config, **options)


def _sparsead_degraded(checkpoint: CheckpointFile = SPARSEAD_CHECKPOINT, **options) -> Policy:
    """The shipped SparseAD with `DEGRADED_TOKEN_NOISE` on its ground-truth tokens."""
    policy = _sparsead(checkpoint, **options)
    source = policy.model.token_source
    source.set_noise(replace(source.noise, **DEGRADED_TOKEN_NOISE))
    policy.name = "sparsead-degraded"
    return policy


def _sparsead_raster(checkpoint: CheckpointFile = SPARSEAD_RASTER_CHECKPOINT, **options) -> Policy:
    """The shipped SparseAD that perceives from the bird's-eye raster (`token_source = "raster"`);
    `raster_visibility=true` gives it rasters with what vehicles hide from the ego left out."""
    from sparsead.checkpoint import read_config

    path = _checkpoint_path(checkpoint, SPARSEAD_RASTER_CHECKPOINT)
    source = read_config(path).token_source
    if source != "raster":
        raise ValueError(f"sparsead-raster needs a checkpoint with token_source 'raster'; {path} has {source!r}")
    policy = _sparsead(path, **options)
    policy.name = "sparsead-raster"
    return policy


def _sparsead_raster_occluded(checkpoint: CheckpointFile = SPARSEAD_RASTER_CHECKPOINT, **options) -> Policy:
    """The shipped raster SparseAD given rasters that leave out what vehicles hide from the ego."""
    policy = _sparsead_raster(checkpoint, raster_visibility=True, **options)
    policy.name = "sparsead-raster-occluded"
    return policy


def _ego_mlp(checkpoint: CheckpointFile = EGO_MLP_CHECKPOINT, **options) -> Policy:
    from sparsead.ego_mlp import EgoMLPPolicy

    return EgoMLPPolicy.from_checkpoint(_checkpoint_path(checkpoint, EGO_MLP_CHECKPOINT), **options)


# ---------------------------------------------------------------------------------- options
class PolicyOptionError(ValueError):
    """An option a policy does not have, or a value that does not parse (the message names both)."""


_TRUE, _FALSE, _NONE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}, {"none", "null"}


def _members(hint: Any) -> tuple | None:
    return typing.get_args(hint) if typing.get_origin(hint) in (Union, types.UnionType) else None


def settable(hint: Any) -> bool:
    """Whether a value of this type can be given as text."""
    if typing.get_origin(hint) is Annotated:
        return settable(typing.get_args(hint)[0])
    members = _members(hint)
    if members is not None:
        return any(settable(m) for m in members if m is not type(None))
    if typing.get_origin(hint) is Literal:
        return True
    if _homogeneous_tuple(hint) is not None:
        return settable(_homogeneous_tuple(hint))
    return isinstance(hint, type) and (hint in (bool, int, float, str) or issubclass(hint, (PurePath, enum.Enum)))


def _homogeneous_tuple(hint: Any) -> Any:
    """The item type of `tuple[X, ...]`, else None."""
    args = typing.get_args(hint)
    return args[0] if typing.get_origin(hint) is tuple and len(args) == 2 and args[1] is Ellipsis else None


def parse_value(text: str, hint: Any) -> Any:
    """`text` as a value of type `hint` (a `tuple[X, ...]` as comma-separated items); ValueError says what
    was expected."""
    if typing.get_origin(hint) is Annotated:
        return parse_value(text, typing.get_args(hint)[0])
    members = _members(hint)
    if members is not None:
        if type(None) in members and text.strip().lower() in _NONE:
            return None
        expected = []
        for member in (m for m in members if m is not type(None) and settable(m)):
            try:
                return parse_value(text, member)
            except ValueError as err:
                expected.append(str(err).removeprefix("expected "))
        raise ValueError("expected " + " or ".join(expected + (["none"] if type(None) in members else [])))
    item = _homogeneous_tuple(hint)
    if item is not None:
        try:
            return tuple(parse_value(part, item) for part in text.split(","))
        except ValueError as err:
            raise ValueError(f"{err} for each of comma-separated items") from None
    if typing.get_origin(hint) is Literal:
        for choice in typing.get_args(hint):
            if str(choice) == text.strip():
                return choice
        raise ValueError(f"expected one of {', '.join(map(str, typing.get_args(hint)))}")
    if hint is bool:
        word = text.strip().lower()
        if word in _TRUE | _FALSE:
            return word in _TRUE
        raise ValueError("expected true or false")
    if hint is int:
        if re.fullmatch(r"[+-]?[0-9]{1,18}", text.strip()):
            return int(text)
        raise ValueError("expected an integer")
    if hint is float:
        try:
            value = float(text)
        except ValueError:
            raise ValueError("expected a number") from None
        if not math.isfinite(value):
            raise ValueError("expected a finite number")
        return value
    if hint is str:
        return text
    if isinstance(hint, type) and issubclass(hint, PurePath):
        if not text.strip():
            raise ValueError("expected a path")
        return hint(text)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        for member in hint:
            if text.strip() in (member.name, str(member.value)):
                return member
        raise ValueError(f"expected one of {', '.join(m.name for m in hint)}")
    raise ValueError(f"a {hint} cannot be given as text")


def _is_checkpoint(hint: Any) -> bool:
    if typing.get_origin(hint) is Annotated:
        return CHECKPOINT_FILE in typing.get_args(hint)[1:]
    members = _members(hint)
    return members is not None and any(_is_checkpoint(m) for m in members)


@dataclass(frozen=True)
class PolicyOption:
    name: str
    hint: Any  # the parameter's type hint
    default: Any

    @property
    def is_checkpoint(self) -> bool:
        return _is_checkpoint(self.hint)

    def parse(self, text: str) -> Any:
        return parse_value(text, self.hint)


def _resolve(spec: str) -> Any:
    """'module:Name[.attr]' -> that object."""
    module, _, qualname = spec.partition(":")
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _target(spec: str) -> Callable:
    """'module:Name[.attr]' -> the callable whose parameters are options; a class stands for its `__init__`."""
    obj = _resolve(spec)
    return obj.__init__ if isinstance(obj, type) else obj


def _options_of(func: Callable) -> dict[str, PolicyOption]:
    """Keyword parameters with defaults and a settable type (others are the factory's to supply)."""
    if func is object.__init__:
        return {}
    try:
        hints = typing.get_type_hints(func, include_extras=True)
    except Exception:  # an unresolvable annotation: fall back on the defaults' types
        hints = {}
    out = {}
    for name, param in inspect.signature(func).parameters.items():
        if name in ("self", "cls") or param.default is inspect.Parameter.empty:
            continue
        if param.kind not in (param.POSITIONAL_OR_KEYWORD, param.KEYWORD_ONLY):
            continue
        hint = hints.get(name, type(param.default) if param.default is not None else str)
        if settable(hint):
            out[name] = PolicyOption(name, hint, param.default)
    return out


@dataclass(frozen=True)
class PolicyEntry:
    factory: Callable[..., Policy]  # a function or a Policy class; its keyword parameters are the options
    description: str
    forwards_to: tuple[str, ...] = ()  # 'module:Name' constructors the factory's **options reach
    source: str = "built in"  # or the import path, or the installed package whose entry point names it

    @property
    def privileged(self) -> bool:
        """Whether the policy reads the simulator: the `privileged` attribute of the Policy protocol
        (envs/policy.py), kept in one place, the policy class (or the factory) itself; a factory that
        builds a class it forwards its options to has that class's (imports its module)."""
        if getattr(self.factory, "privileged", False):
            return True
        return any(getattr(_resolve(spec), "privileged", False) for spec in self.forwards_to)

    def __iter__(self):  # the old (factory, description, privileged) tuple
        return iter((self.factory, self.description, self.privileged))

    def __getitem__(self, index: int):
        return tuple(self)[index]

    def own_options(self) -> dict[str, PolicyOption]:
        return _options_of(self.factory.__init__ if isinstance(self.factory, type) else self.factory)

    def options(self) -> dict[str, PolicyOption]:
        """Every option, the forwarded ones included (imports the constructors' modules)."""
        return _all_options(self)

    def option(self, key: str) -> PolicyOption:
        own = self.own_options()
        if key in own:
            return own[key]
        every = self.options()
        if key not in every:
            known = ", ".join(every) or "none"
            raise PolicyOptionError(f"unknown option {key!r}; its options: {known}")
        return every[key]


@lru_cache(maxsize=None)
def _all_options(entry: PolicyEntry) -> dict[str, PolicyOption]:
    out = dict(entry.own_options())
    for spec in entry.forwards_to:
        for name, option in _options_of(_target(spec)).items():
            out.setdefault(name, option)
    return out


POLICIES: dict[str, PolicyEntry] = {
    "expert": PolicyEntry(_expert, "privileged route-following IDM with gap acceptance (SUMO: SUMO's driver)",
                          ("eval.policies.expert:ExpertPolicy",)),
    "constant-velocity": PolicyEntry(_constant_velocity, "straight ahead at the current speed",
                                     ("eval.policies.baselines:ConstantVelocityPolicy",)),
    "brake": PolicyEntry(_brake, "brake to a stop and stay", ("eval.policies.baselines:BrakePolicy",)),
    "sparsead": PolicyEntry(_sparsead, "SparseAD (PyTorch), the shipped `small` checkpoint",
                            ("sparsead.policy:SparseADPolicy",)),
    "sparsead-degraded": PolicyEntry(_sparsead_degraded, "shipped SparseAD with noisy, lossy perception tokens",
                                     ("eval.policies:_sparsead", "sparsead.policy:SparseADPolicy")),
    "sparsead-raster": PolicyEntry(_sparsead_raster, "SparseAD perceiving from the bird's-eye raster (a CNN and sparse "
                                   "sampling), the shipped raster checkpoint",
                                   ("eval.policies:_sparsead", "sparsead.policy:SparseADPolicy")),
    "sparsead-raster-occluded": PolicyEntry(_sparsead_raster_occluded, "the shipped raster SparseAD on rasters "
                                            "with what vehicles hide from the ego left out (2-D ray casting)",
                                            ("eval.policies:_sparsead_raster", "eval.policies:_sparsead",
                                             "sparsead.policy:SparseADPolicy")),
    "ego-mlp": PolicyEntry(_ego_mlp, "MLP on ego status, ego history and command only (AD-MLP foil)",
                           ("sparsead.ego_mlp:EgoMLPPolicy",)),
}


ENTRY_POINT_GROUP = "sparsead.policies"  # installed packages register their policies here


class UnknownPolicyError(KeyError):
    """A policy name that is neither built in, nor an importable `package.module:factory`, nor an
    installed entry point; or one that two of these claim. The message is one line naming it."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def _first_doc_line(obj: Any) -> str:
    lines = (inspect.getdoc(obj) or "").strip().splitlines()
    return lines[0] if lines else ""


def _entry_for(obj: Any, source: str) -> PolicyEntry:
    """A policy entry for an object found outside the registry: a `PolicyEntry`, or a factory / Policy
    class (its docstring's first line describes it, a `privileged` attribute marks it privileged)."""
    if isinstance(obj, PolicyEntry):
        return replace(obj, source=source)
    if not callable(obj):
        raise UnknownPolicyError(f"{source}: {obj!r} is not a policy factory, a Policy class or a PolicyEntry")
    return PolicyEntry(obj, _first_doc_line(obj), source=source)


@lru_cache(maxsize=None)
def installed_policies() -> dict[str, importlib.metadata.EntryPoint]:
    """Policies that installed packages register under the `sparsead.policies` entry-point group."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        other = found.get(ep.name)
        if other is not None and other.value != ep.value:
            raise UnknownPolicyError(
                f"policy {ep.name!r} is registered twice, by {_dist_name(other)} ({other.value}) and by "
                f"{_dist_name(ep)} ({ep.value}); run one by its import path")
        found[ep.name] = ep
    return found


def _dist_name(ep: importlib.metadata.EntryPoint) -> str:
    return ep.dist.name if ep.dist is not None else "an installed package"


def _import_path_entry(spec: str) -> PolicyEntry:
    module, _, qualname = spec.partition(":")
    if not module or not qualname or not re.fullmatch(r"[\w.]+", module) or not re.fullmatch(r"[\w.]+", qualname):
        raise UnknownPolicyError(f"policy {spec!r}: an import path is package.module:factory")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as err:
        raise UnknownPolicyError(f"policy {spec!r}: cannot import {module!r} ({err})") from None
    for part in qualname.split("."):
        if not hasattr(obj, part):
            raise UnknownPolicyError(f"policy {spec!r}: module {module!r} has no {qualname!r}")
        obj = getattr(obj, part)
    return _entry_for(obj, spec)


# Policy objects handed to `eval.api.run_suite` (they live in this process only; see `register_object`).
_OBJECTS: dict[str, PolicyEntry] = {}


def register_object(name: str, policy: Policy) -> None:
    """Make a policy object runnable by `name` in this process (no registry, no import path): every
    episode gets this same object, `reset(seed)` between episodes. The name must be new."""
    if name in POLICIES or name in installed_policies() or ":" in name:
        raise UnknownPolicyError(f"policy object name {name!r} is taken (built in, installed, or an import path)")
    held = _OBJECTS.get(name)
    if held is not None and held.factory() is not policy:
        raise UnknownPolicyError(f"another policy object is already running as {name!r} in this process")
    def factory() -> Policy:
        return policy

    factory.privileged = bool(getattr(policy, "privileged", False))  # the object's own flag, as a class's
    _OBJECTS[name] = PolicyEntry(factory, _first_doc_line(type(policy)), source="an object in this process")
    policy_entry.cache_clear()


def unregister_object(name: str) -> None:
    _OBJECTS.pop(name, None)
    policy_entry.cache_clear()


@lru_cache(maxsize=None)
def policy_entry(name: str) -> PolicyEntry:
    """The entry of a built-in policy name, an import path `package.module:factory`, or a name an
    installed package registers (entry-point group `sparsead.policies`), or of a policy object
    registered in this process; UnknownPolicyError otherwise, and for a name that both a built-in and
    an installed package claim."""
    if name in _OBJECTS:
        return _OBJECTS[name]
    installed = installed_policies()
    if name in POLICIES:
        if name in installed:
            ep = installed[name]
            raise UnknownPolicyError(f"policy {name!r} is built in and also registered by {_dist_name(ep)} "
                                     f"({ep.value}); run theirs by its import path {ep.value}")
        return POLICIES[name]
    if ":" in name:
        return _import_path_entry(name)
    if name in installed:
        ep = installed[name]
        try:
            obj = ep.load()
        except Exception as err:  # a broken package: one line naming it
            raise UnknownPolicyError(f"policy {name!r} ({_dist_name(ep)}, {ep.value}) does not load: "
                                     f"{type(err).__name__}: {err}") from None
        return _entry_for(obj, f"{_dist_name(ep)} ({ep.value})")
    extra = f"; installed: {', '.join(installed)}" if installed else ""
    raise UnknownPolicyError(f"unknown policy {name!r}; built in: {', '.join(POLICIES)}{extra}; "
                             "or an import path package.module:factory")


def known_policy_names() -> list[str]:
    """Built-in and installed policy names (import paths are not listed: any importable one works)."""
    return list(POLICIES) + [n for n in installed_policies() if n not in POLICIES]


def make_policy(name: str, **options) -> Policy:
    return policy_entry(name).factory(**options)


def resolve_policy_options(name: str, given: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    """`given` ({key: text or value}) checked against policy `name`'s options, text parsed; sorted
    (key, value) pairs, hashable. A checkpoint given must exist."""
    try:
        entry = policy_entry(name)
    except UnknownPolicyError as err:
        raise PolicyOptionError(str(err)) from None
    out = {}
    for key, value in given.items():
        try:
            option = entry.option(key)
            if isinstance(value, str):
                value = option.parse(value)
            if option.is_checkpoint and value is not None and not Path(value).is_file():
                raise ValueError(f"no such file {str(value)!r}")
        except ValueError as err:  # PolicyOptionError included
            shown = f"{key}={value}" if isinstance(value, str) else key
            raise PolicyOptionError(f"{name}:{shown}: {err}") from None
        out[key] = value
    return tuple(sorted(out.items()))


def parse_policy_option(item: str) -> tuple[str, str, str]:
    """'POLICY:KEY=VALUE' -> (policy, key, value text); POLICY may be an import path with its own ':'."""
    head, eq, value = item.partition("=")
    policy, sep, key = head.rpartition(":")
    if not (sep and eq and policy.strip() and key.strip()):
        raise PolicyOptionError(f"{item!r}: expected POLICY:KEY=VALUE")
    return policy.strip(), key.strip(), value


@lru_cache(maxsize=32)
def _sha256(path: Path, mtime_ns: int, size: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str | None:
    """The content hash of a file (None when there is none)."""
    path = Path(path).resolve()
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return _sha256(path, st.st_mtime_ns, st.st_size)


def _jsonable(value: Any) -> Any:
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, enum.Enum):
        return value.name
    return value


def describe_policy_options(name: str, options: tuple[tuple[str, Any], ...] | Mapping[str, Any] = ()) -> dict:
    """The resolved options of a policy as run: every option it has (its factory's and those its
    `**options` reach) with the value given or its default, so a run names each choice it was made
    with (SparseAD's `plan_selection`, for one) and giving a default changes nothing; checkpoint files
    as {'path', 'sha256'} (the default one too). JSON-ready."""
    entry = policy_entry(name)
    given = dict(options)
    out = {}
    for key in sorted(set(entry.options()) | set(given)):
        option = entry.option(key)
        value = given.get(key, option.default)
        if option.is_checkpoint and value is not None:
            path = Path(value).resolve()
            value = {"path": str(path), "sha256": file_sha256(path)}
        out[key] = _jsonable(value)
    return out
