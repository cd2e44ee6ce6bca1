"""The flights of a fleet: a folder searched for what the readers recognise, or a CSV /
YAML manifest; each flight's input files and their content hashes (see :mod:`fusion.fleet`)."""
from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from fusion.errors import InputError
from fusion.io.detect import detect_format
from fusion.sensors import LOG_GRADES as GRADES

_SKIP_NAMES = {"__pycache__", ".git", ".tmp"}

@dataclass
class FlightSpec:
    """One flight of a fleet: its input, output folder name, grade and ``--set`` pairs."""
    path: str
    name: str
    grade: str | None = None
    overrides: list = field(default_factory=list)   #: ``KEY=VALUE`` strings, as ``--set`` takes them
    where: str | None = None                        #: manifest file:line it came from
    _files: list | None = field(default=None, repr=False, compare=False)

    def files(self) -> list[Path]:
        """:func:`input_files` of the flight (listed once)."""
        if self._files is None:
            self._files = input_files(self.path)
        return self._files

    def size(self) -> int:
        return sum(f.stat().st_size for f in self.files())


# --- inputs: a folder or a manifest ----------------------------------------------------------
def _recognised(path: Path) -> str | None:
    try:
        return detect_format(path)
    except (InputError, OSError):
        return None


def _config_files(folder: Path) -> list[Path]:
    return sorted(c for c in folder.iterdir() if c.is_file() and c.suffix.lower() in (".yaml", ".yml"))


def _scan(folder: Path, found: list[Path]) -> None:
    """Flights under ``folder``: its KF-GINS configs (the folder's other files are their
    data), else the folder itself when it is a log folder, else each recognised file;
    then the subfolders."""
    configs = _config_files(folder)
    if configs:
        found.extend(configs)
    elif _recognised(folder) in ("inertialnav", "comma2k19", "kitti_gtsam"):
        found.append(folder)
        return
    else:
        found.extend(f for f in sorted(folder.iterdir()) if f.is_file() and not f.name.startswith(".")
                     and _recognised(f) is not None)
    for sub in sorted(folder.iterdir()):
        if sub.is_dir() and sub.name not in _SKIP_NAMES and not sub.name.startswith("."):
            _scan(sub, found)


def _names(paths: list[Path], root: Path) -> list[str]:
    """Output folder names: the file stem (a config: its folder's name when it is the only
    one there), lengthened by parent folders until unique."""
    def parts(p: Path) -> list[str]:
        rp, rr = p.resolve(), root.resolve()
        q = list(rp.relative_to(rr).parts if rp.is_relative_to(rr) and rp != rr else rp.parts[1:])
        if p.suffix.lower() in (".yaml", ".yml") and len(q) > 1 and len(_config_files(p.parent)) == 1:
            q = q[:-1]
        elif q:
            q[-1] = Path(q[-1]).stem if p.is_file() else q[-1]
        return [re.sub(r"[^\w.+-]", "_", s) for s in (q or [p.stem])]
    ps = [parts(p) for p in paths]
    depth = [1] * len(ps)
    while True:
        names = ["_".join(q[-d:]) for q, d in zip(ps, depth)]
        dup = {n for n in names if names.count(n) > 1}
        grow = [i for i, n in enumerate(names) if n in dup and depth[i] < len(ps[i])]
        if not grow:
            break
        for i in grow:
            depth[i] += 1
    seen: dict = {}
    for i, n in enumerate(names):           # identical paths to the end: number them
        seen[n] = seen.get(n, 0) + 1
        if seen[n] > 1:
            names[i] = f"{n}-{seen[n]}"
    return names


def find_flights(folder) -> list[FlightSpec]:
    """Every flight under ``folder`` (recursively) that the readers recognise."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError("not a folder", folder)
    found: list[Path] = []
    _scan(root, found)
    if not found:
        raise InputError("no log or config the readers recognise in this folder (searched recursively)", folder)
    return [FlightSpec(path=str(p.resolve()), name=n) for p, n in zip(found, _names(found, root))]


def _set_pairs(value, where: str) -> list[str]:
    """A manifest's ``set`` entry as ``KEY=VALUE`` strings: a mapping, a list of pairs, or
    pairs separated by ``;``."""
    if value is None or value == "":
        return []
    if isinstance(value, dict):
        return [f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in value.items()]
    items = value if isinstance(value, list) else [s for s in str(value).split(";")]
    out = [str(s).strip() for s in items if str(s).strip()]
    bad = [s for s in out if "=" not in s or s.startswith("=")]
    if bad:
        raise InputError(f"set: expected KEY=VALUE pairs (separated by ';'), got {bad[0]!r}", *where)
    return out


_MANIFEST_KEYS = ("path", "grade", "set", "name")


def _entry(raw: dict, base: Path, where) -> FlightSpec:
    unknown = [k for k in raw if k not in _MANIFEST_KEYS]
    if unknown:
        raise InputError(f"unknown column/key {unknown[0]!r}; expected {', '.join(_MANIFEST_KEYS)}", *where)
    if not raw.get("path"):
        raise InputError("missing path", *where)
    p = Path(str(raw["path"])).expanduser()
    p = p if p.is_absolute() else base / p
    if not p.exists():
        raise InputError(f"no such file or folder: {p}", *where)
    grade = raw.get("grade") or None
    if grade is not None and grade not in GRADES:
        raise InputError(f"unknown grade {grade!r}; choose one of {', '.join(GRADES)}", *where)
    return FlightSpec(path=str(p.resolve()), name=str(raw.get("name") or ""), grade=grade,
                      overrides=_set_pairs(raw.get("set"), where), where=f"{where[0]}:{where[1]}")


def read_manifest(path) -> list[FlightSpec]:
    """Flights listed in a CSV (header ``path[,grade][,set][,name]``) or YAML manifest (a
    list of paths or of mappings with those keys, or ``{flights: [...]}``). Relative paths
    resolve against the manifest's folder; ``set`` is ``KEY=VALUE`` pairs (``;``-separated
    in CSV; a mapping or list in YAML). Problems name the manifest's line."""
    mp = Path(path)
    base = mp.resolve().parent
    specs: list[FlightSpec] = []
    if mp.suffix.lower() == ".csv":
        with open(mp, newline="") as fh:
            rows = [r for r in csv.reader(fh)]
        body = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)
                and not r[0].lstrip().startswith("#")]
        if not body:
            raise InputError("empty manifest", mp)
        (hline, header), body = body[0], body[1:]
        header = [h.strip().lower() for h in header]
        if "path" not in header:
            raise InputError("the header needs a 'path' column", mp, hline)
        for line, r in body:
            if len(r) > len(header):
                raise InputError(f"{len(r)} fields, the header has {len(header)}", mp, line)
            specs.append(_entry({h: (c.strip() or None) for h, c in zip(header, r)}, base, (mp, line)))
    elif mp.suffix.lower() in (".yaml", ".yml"):
        import yaml
        try:
            node = yaml.compose(mp.read_text())
        except yaml.YAMLError as e:
            mk = getattr(e, "problem_mark", None)
            raise InputError(f"not valid YAML: {getattr(e, 'problem', e)}", mp, mk.line + 1 if mk else None) from None
        data = yaml.safe_load(mp.read_text())
        if isinstance(data, dict) and "flights" in data:
            items = data["flights"]
            node = next(v for k, v in node.value if k.value == "flights")
        else:
            items = data
        if not isinstance(items, list) or not items:
            raise InputError("a manifest is a non-empty list of flights (paths, or mappings with path, grade, set, "
                             "name)", mp, 1)
        for item, sub in zip(items, node.value):
            where = (mp, sub.start_mark.line + 1)
            raw = {"path": item} if isinstance(item, str) else item
            if not isinstance(raw, dict):
                raise InputError("a flight is a path or a mapping with path, grade, set, name", *where)
            specs.append(_entry(raw, base, where))
    else:
        raise InputError("a manifest is a .csv or .yaml file (or give a folder)", mp)
    unnamed = [s for s in specs if not s.name]
    for s, n in zip(unnamed, _names([Path(s.path) for s in unnamed], base)):
        s.name = n
    names = [s.name for s in specs]
    dup = next((s for s in specs if names.count(s.name) > 1), None)
    if dup is not None:
        raise InputError(f"two flights named {dup.name!r}: give them distinct names", dup.where)
    return specs


def flights_from(source) -> list[FlightSpec]:
    """:func:`find_flights` for a folder, :func:`read_manifest` for a file."""
    p = Path(source)
    if not p.exists():
        raise InputError("no such file or folder", source)
    return find_flights(p) if p.is_dir() else read_manifest(p)


# --- the files a flight depends on, and their hashes ----------------------------------------
def input_files(path) -> list[Path]:
    """The files a flight's result depends on: every file of a log folder; a config and the
    existing files its values name (its IMU, GNSS, ... files); else the file itself."""
    p = Path(path)
    if p.is_dir():
        return sorted(f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts)
    files = [p]
    if p.suffix.lower() in (".yaml", ".yml"):
        import yaml
        try:
            data = yaml.load(p.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        except (yaml.YAMLError, OSError, UnicodeDecodeError):
            data = None
        stack = [data]
        while stack:
            v = stack.pop()
            if isinstance(v, dict):
                stack.extend(v.values())
            elif isinstance(v, list):
                stack.extend(v)
            elif isinstance(v, str) and v and len(v) < 4096:
                q = Path(v).expanduser()
                q = q if q.is_absolute() else p.parent / q
                with contextlib.suppress(OSError):
                    if q.is_file() and q.resolve() != p.resolve():
                        files.append(q)
    return files


def _file_hash(f: Path, cache: dict) -> str:
    """SHA-256 of a file's bytes; reused from ``cache`` while its size and mtime are unchanged."""
    st = f.stat()
    key = str(f.resolve())
    hit = cache.get(key)
    if hit and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
        return hit[2]
    h = hashlib.sha256()
    with open(f, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    cache[key] = [st.st_size, st.st_mtime_ns, h.hexdigest()]
    return cache[key][2]
