"""Build SUMO networks from their sources into a content-addressed cache.

A network source is a folder under `scenarios/sumo/networks/<name>/` holding either plain-XML
files for netconvert (`*.nod.xml`, `*.edg.xml`, optional `*.con.xml`, `*.tll.xml`, `*.typ.xml`), OpenStreetMap
files (`*.osm`, imported with `netconvert --osm-files`, their coordinates moved to the origin), or a `netgenerate.args` file (netgenerate options,
one or more per line, `#` comments). An optional `netconvert.args` adds options to the netconvert call
(an option it names replaces the same one of NETCONVERT_OPTIONS); alone, it is the whole input, e.g.
`--sumo-net-file ${SUMO_HOME}/tools/game/DRT/osm.net.xml`: `${SUMO_HOME}` is the installed eclipse-sumo
package's, so the networks that package ships are used from it, never copied into the repository, and
`${SOURCE_DIR}` the source folder (for a file of ours the options name).

The built `net.net.xml` lands in `<cache>/sumo/<hash>/`, `<cache>` being `$SPARSEAD_CACHE_DIR` or
`~/.cache/sparsead`, and `<hash>` the SHA-256 of the source files, the tool's version and the build
recipe (and of every file the options name, such as a network of the SUMO package). Builds go to a temporary folder beside it that is renamed into place at the end, so several
processes may build the same network at once: the first rename wins, the others drop their copy.
Generated networks are never written into the source tree.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from scenarios.sumo_params import NETCONVERT_OPTIONS, NETWORKS_DIR, read_args

RECIPE_VERSION = "1"  # bump when the options (these, NETCONVERT_OPTIONS) change the output
NET_FILE = "net.net.xml"
_NETGENERATE_OPTIONS = ["--offset.disable-normalization", "true"]
_SOURCE_SUFFIXES = (".nod.xml", ".edg.xml", ".con.xml", ".tll.xml", ".typ.xml", ".osm")
SUMO_HOME_VARIABLE = "${SUMO_HOME}"
SOURCE_DIR_VARIABLE = "${SOURCE_DIR}"  # the network source folder itself
# An OpenStreetMap import's coordinates are UTM, millions of metres: moved to the origin (as netconvert does
# by default), else a float32 observation of a world position would lose its centimetres.
OSM_OPTIONS = ["--offset.disable-normalization", "false"]
_ARGS_FILES = ("netgenerate.args", "netconvert.args")


class NetworkBuildError(RuntimeError):
    """netconvert / netgenerate failed or the source folder is not a network source."""


@dataclass(frozen=True)
class BuiltNetwork:
    name: str
    net_file: Path
    content_hash: str
    built_now: bool  # False when it came from the cache


def cache_root() -> Path:
    """`$SPARSEAD_CACHE_DIR/sumo` or `~/.cache/sparsead/sumo`."""
    base = os.environ.get("SPARSEAD_CACHE_DIR") or os.path.join("~", ".cache", "sparsead")
    return Path(base).expanduser() / "sumo"


def sumo_home() -> Path:
    import sumo  # the eclipse-sumo wheel

    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str) -> str:
    candidate = sumo_home() / "bin" / name
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise NetworkBuildError(f"SUMO tool '{name}' not found (install eclipse-sumo)")
    return found


def tool_env() -> dict[str, str]:
    """Environment for SUMO subprocesses: SUMO_HOME set, its bin first on PATH."""
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    env["PATH"] = str(sumo_home() / "bin") + os.pathsep + env.get("PATH", "")
    return env


@functools.lru_cache(maxsize=None)
def tool_version(tool: str) -> str:
    out = subprocess.run([sumo_binary(tool), "--version"], capture_output=True, text=True, env=tool_env())
    first = (out.stdout or out.stderr).strip().splitlines()
    return first[0] if first else "unknown"


def source_files(source_dir: Path) -> list[Path]:
    files = sorted(
        p for p in source_dir.iterdir() if p.is_file() and (p.name.endswith(_SOURCE_SUFFIXES) or p.name in _ARGS_FILES)
    )
    return files


def _tool_for(source_dir: Path) -> str:
    return "netgenerate" if (source_dir / "netgenerate.args").exists() else "netconvert"


def netconvert_args(source_dir: Path) -> list[str]:
    """The source's `netconvert.args`, `${SUMO_HOME}` and `${SOURCE_DIR}` expanded ([] without the file)."""
    path = source_dir / "netconvert.args"
    if not path.exists():
        return []
    return [a.replace(SUMO_HOME_VARIABLE, str(sumo_home())).replace(SOURCE_DIR_VARIABLE, str(source_dir.resolve()))
            for a in read_args(path)]


def _named_files(args: list[str]) -> list[Path]:
    """Files the options name (input networks, OSM files, type maps), comma-separated lists included."""
    return [Path(p) for a in args if not a.startswith("-") for p in a.split(",") if os.path.isfile(p)]


def _merge_options(base: list[str], extra: list[str]) -> list[str]:
    """`base` without the options `extra` sets (netconvert refuses an option given twice), then `extra`."""
    overridden = {a.lstrip("-").split("=", 1)[0] for a in extra if a.startswith("-")}
    out, i = [], 0
    while i < len(base):
        key = base[i].lstrip("-").split("=", 1)[0]
        takes_value = "=" not in base[i] and i + 1 < len(base) and not base[i + 1].startswith("-")
        if key not in overridden:
            out += base[i : i + 1 + takes_value]
        i += 1 + takes_value
    return out + extra


def content_hash(source_dir: Path) -> str:
    files = source_files(source_dir) + _named_files(netconvert_args(source_dir))
    h = hashlib.sha256()
    tool = _tool_for(source_dir)
    h.update(f"recipe={RECIPE_VERSION}\ntool={tool}\nversion={tool_version(tool)}\n".encode())
    if tool == "netgenerate" and (source_dir / "netconvert.args").exists():
        h.update(f"netconvert={tool_version('netconvert')}\n".encode())
    for f in files:
        data = f.read_bytes()
        h.update(f"{f.name}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()


def _commands(source_dir: Path, out_file: str) -> list[list[str]]:
    files = source_files(source_dir)
    def by_suffix(suffix):
        return [str(f) for f in files if f.name.endswith(suffix)]
    extra = netconvert_args(source_dir)
    if (source_dir / "netgenerate.args").exists():
        generated = "generated.net.xml" if extra else out_file
        cmds = [[sumo_binary("netgenerate"), *read_args(source_dir / "netgenerate.args"), *_NETGENERATE_OPTIONS,
                 "-o", generated]]
        if extra:  # post-process the generated net
            cmds.append([sumo_binary("netconvert"), "-s", generated, *_merge_options(NETCONVERT_OPTIONS, extra),
                         "-o", out_file])
        return cmds
    nodes, edges, osm = by_suffix(".nod.xml"), by_suffix(".edg.xml"), by_suffix(".osm")
    cmd = [sumo_binary("netconvert")]
    base = NETCONVERT_OPTIONS
    if nodes and edges:
        cmd += ["--node-files", ",".join(nodes), "--edge-files", ",".join(edges)]
    elif osm:
        cmd += ["--osm-files", ",".join(osm)]
        base = _merge_options(base, OSM_OPTIONS)
    elif not extra:
        raise NetworkBuildError(f"{source_dir}: a network source needs *.nod.xml and *.edg.xml, *.osm, "
                                "netgenerate.args or netconvert.args")
    for suffix, option in ((".con.xml", "--connection-files"), (".tll.xml", "--tllogic-files"), (".typ.xml", "--type-files")):
        if by_suffix(suffix):
            cmd += [option, ",".join(by_suffix(suffix))]
    return [cmd + _merge_options(base, extra) + ["-o", out_file]]


def build_network(source: str | Path, cache_dir: str | Path | None = None) -> BuiltNetwork:
    """Build (or fetch from the cache) the network of a source folder or a name under NETWORKS_DIR."""
    source_dir = Path(source) if (isinstance(source, Path) or os.sep in str(source)) else NETWORKS_DIR / str(source)
    if not source_dir.is_dir():
        raise NetworkBuildError(f"network source folder {source_dir} does not exist")
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    digest = content_hash(source_dir)
    final = root / digest
    net_file = final / NET_FILE
    if net_file.exists():
        return BuiltNetwork(source_dir.name, net_file, digest, built_now=False)

    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{digest[:12]}-", dir=root))
    os.chmod(tmp, 0o755)  # mkdtemp makes it private; the cache may be shared
    try:
        commands = _commands(source_dir, NET_FILE)
        for cmd in commands:
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, env=tool_env())
            if proc.returncode != 0 or not (tmp / cmd[-1]).exists():
                raise NetworkBuildError(
                    f"{Path(cmd[0]).name} failed for network '{source_dir.name}' (exit {proc.returncode}):\n"
                    f"{(proc.stderr or proc.stdout).strip()[-2000:]}"
                )
        (tmp / "build.json").write_text(json.dumps({
            "network": source_dir.name,
            "source_dir": str(source_dir),
            "sources": [f.name for f in source_files(source_dir)],
            "commands": commands,
            "tool_version": tool_version(_tool_for(source_dir)),
            "recipe": RECIPE_VERSION,
            "built_unix_s": time.time(),
        }, indent=2))
        if final.exists() and not net_file.exists():  # a broken leftover
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.rename(tmp, final)  # atomic; fails if another process got there first
        except OSError:
            if not net_file.exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return BuiltNetwork(source_dir.name, net_file, digest, built_now=True)
