"""Seeded mutation fuzzing of the example case files (``examples/*.toml``).

Every example is mutated key by key (deleted; set to nan, +-inf, -1, 0, 1e300, 1e-300,
-1e-300, 10**12, a string, a list, a table, a boolean; scaled by 10 and 1/10), table by
table (deleted, swapped with another table of the same or another example, replaced by a
number) and as text (truncated, re-encoded as Latin-1 / UTF-16, bytes flipped, emptied),
plus the inconsistent cases of issue 15 (``[flow] H`` != the mesh's, ``y0`` outside, a
grain as large as the channel, a non-XDMF file read as XDMF, an unknown SNES type).

Each mutation goes through :func:`nonlocal_fem.app.case.load_case` and, when accepted,
through building the mesh and the problem (``case.problem()``, which checks the
boundary names). Allowed outcomes:

- a :class:`CaseError` (a ValueError) whose message is one line naming the mutated key
  (or table, or the case file for a text mutation);
- acceptance, with every number in the parsed case finite, and only for values that can
  make sense (a non-finite number, or a value of the wrong type, must be refused).

A seeded sample of 30 refused mutations runs through ``nonlocal_fem.app.cli.main``: exit 2
and one stderr line naming the key. A seeded sample of the accepted mutations of the small 1D cases (and one coupled one)
is solved through ``nonlocal_fem.app.cli.main``: the run must either exit 2 with a one-line
message and no traceback, or exit 0 with a finite, consistent result (profile on the
mesh's [y0, y0 + H], velocity equal to the wall velocity at y0, shear rate >= 0 and
within the maximum-principle bounds of eq. 4: between the smallest and the largest of
the local shear rate and the boundary shear rates, with zero-flux walls).

Seed and sample size: ``FUZZ_SEED`` and ``FUZZ_SOLVES`` environment variables;
``FUZZ_LOG=file`` writes every outcome to that file.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import random
import signal
import tomllib
from pathlib import Path

import numpy as np

from nonlocal_fem.app.case import load_case
from nonlocal_fem.errors import CaseError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
SEED = int(os.environ.get("FUZZ_SEED", "20261221"))
N_SOLVES = int(os.environ.get("FUZZ_SOLVES", "24"))
N_CLI_REJECTED = 30  # refused mutations also run through the CLI
SOLVE_SECONDS = 120  # a solve taking longer than this counts as a hang

NAN, INF = float("nan"), float("inf")


# --- a minimal TOML writer (the subset the case files use) ---------------------------


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _is_table_list(v) -> bool:
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def dumps(data: dict) -> str:
    out = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict) and not _is_table_list(v)}
    for k, v in scalars.items():
        out.append(f"{json.dumps(k)} = {_value(v)}")

    def table(name, t):
        out.append(f"[{name}]")
        subs = {}
        for k, v in t.items():
            if isinstance(v, dict) and v:
                subs[k] = v
            else:
                out.append(f"{json.dumps(k)} = {_value(v)}")
        for k, v in subs.items():
            table(f"{name}.{json.dumps(k)}", v)

    for k, v in data.items():
        if isinstance(v, dict):
            table(json.dumps(k), v)
        elif _is_table_list(v):
            for t in v:
                out.append(f"[[{json.dumps(k)}]]")
                out.extend(f"{json.dumps(a)} = {_value(b)}" for a, b in t.items())
    return "\n".join(out) + "\n"


# --- mutations ---------------------------------------------------------------------


def _base(path: Path) -> dict:
    """The example as a dict with its file paths made absolute (so a mutated copy
    written elsewhere reads the same mesh)."""
    data = tomllib.loads(path.read_text())
    if "path" in data.get("mesh", {}):
        data["mesh"]["path"] = str((path.parent / data["mesh"]["path"]).resolve())
    return data


def _leaves(d, prefix=()):
    """(path, value) of every key (tables of tables and arrays of tables recursed)."""
    for k, v in d.items():
        p = prefix + (k,)
        if isinstance(v, dict):
            yield from _leaves(v, p)
        elif _is_table_list(v):
            for i, t in enumerate(v):
                yield from _leaves(t, p + (i,))
        else:
            yield p, v


def _set(data: dict, path: tuple, value, delete=False) -> dict:
    data = copy.deepcopy(data)
    node = data
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class Mutation:
    """One mutated case: a dict (or raw bytes) plus what was changed."""

    def __init__(self, case: str, label: str, names: tuple, data=None, raw: bytes | None = None,
                 must_reject: bool = False, solve_ok: bool = True):
        self.case, self.label, self.names = case, label, names
        self.data, self.raw = data, raw
        self.must_reject = must_reject  # a value no case may accept
        self.solve_ok = solve_ok  # eligible for the solve sample

    def __repr__(self):
        return f"{self.case}: {self.label}"

    def write(self, directory: Path) -> Path:
        """Write the case as ``directory/<example>.toml`` (its name in the messages)."""
        directory.mkdir()
        path = directory / f"{self.case}.toml"
        path.write_bytes(self.raw if self.raw is not None else dumps(self.data).encode())
        return path


def _key_names(path: tuple) -> tuple:
    """Words a message about this key must contain one of: the key (and, for a
    [[bc]] block, the block's number)."""
    names = [str(k) for k in path if not isinstance(k, int)]
    return (names[-1],)


def key_mutations(name: str, data: dict) -> list[Mutation]:
    muts = []
    for path, v in _leaves(data):
        label = ".".join(str(k) for k in path)
        names = _key_names(path)
        muts.append(Mutation(name, f"delete {label}", names, _set(data, path, None, delete=True)))
        if _is_number(v):
            for bad in (NAN, INF, -INF, "x", [1.0], {"a": 1.0}, True):
                muts.append(Mutation(name, f"{label} = {bad!r}", names, _set(data, path, bad),
                                     must_reject=True))
            for edge in (-1, 0, 1e300, 1e-300, -1e-300, 10**12, v * 10, v / 10):
                if isinstance(v, int) and isinstance(edge, float) and edge == int(edge):
                    edge = int(edge)
                muts.append(Mutation(name, f"{label} = {edge!r}", names, _set(data, path, edge)))
        elif isinstance(v, str):
            for bad in ("", "x", 1, 1e300, [v], {"a": v}, True):
                must = path[-1] != "where" or not isinstance(bad, int)
                muts.append(Mutation(name, f"{label} = {bad!r}", names, _set(data, path, bad),
                                     must_reject=must and path[-1] != "where"))
        elif isinstance(v, list):
            for bad in ([], "x", 1.0, [NAN], [{"a": 1}]):
                muts.append(Mutation(name, f"{label} = {bad!r}", names, _set(data, path, bad),
                                     must_reject=bad != []))
        elif isinstance(v, bool):
            for bad in ("true", 1, NAN):
                muts.append(Mutation(name, f"{label} = {bad!r}", names, _set(data, path, bad),
                                     must_reject=True))
    return muts


def table_mutations(name: str, data: dict, others: dict[str, dict]) -> list[Mutation]:
    muts = []
    tables = [k for k, v in data.items() if isinstance(v, dict) or _is_table_list(v)]
    for t in tables:
        muts.append(Mutation(name, f"delete [{t}]", (t,), _set(data, (t,), None, delete=True)))
        muts.append(Mutation(name, f"[{t}] = 1.0", (t,), _set(data, (t,), 1.0), must_reject=True))
        for u in tables:
            if u != t and isinstance(data[u], dict) and isinstance(data[t], dict):
                muts.append(Mutation(name, f"[{t}] := [{u}]", (t, u),
                                     _set(data, (t,), copy.deepcopy(data[u]))))
    for oname, odata in others.items():  # the same table from another example
        for t in ("mesh", "flow", "law", "closure", "bc"):
            if t in odata and t in data and odata[t] != data[t]:
                muts.append(Mutation(name, f"[{t}] from {oname}", (t, "where", "kind"),
                                     _set(data, (t,), copy.deepcopy(odata[t]))))
    if _is_table_list(data.get("bc")):
        bcs = data["bc"]
        muts.append(Mutation(name, "duplicate [[bc]] #1", ("bc", "where", "conditions"),
                             _set(data, ("bc",), bcs + [dict(bcs[0])])))
    return muts


def text_mutations(name: str, path: Path, rng: random.Random) -> list[Mutation]:
    text = path.read_text()
    raw = text.encode()
    fname = (path.name,)
    muts = [Mutation(name, "empty file", fname, raw=b""),
            Mutation(name, "latin-1 (µ in a comment)", fname,
                     raw=("# grain size µm\n" + text).encode("latin-1")),
            Mutation(name, "UTF-16", fname, raw=text.encode("utf-16")),
            Mutation(name, "binary garbage", fname, raw=bytes(rng.randrange(256) for _ in range(200))),
            Mutation(name, "NUL byte", fname, raw=raw[:len(raw) // 2] + b"\0" + raw[len(raw) // 2:])]
    for _ in range(6):
        cut = rng.randrange(1, len(raw))
        # a cut on a line boundary can leave a valid, shorter case: the key names are
        # unknown then, so the message may name any key or the file
        muts.append(Mutation(name, f"truncated at byte {cut}", fname + ("*",), raw=raw[:cut]))
    for _ in range(4):
        pos = rng.randrange(len(raw))
        flipped = raw[:pos] + bytes([raw[pos] ^ 0x80]) + raw[pos + 1:]
        muts.append(Mutation(name, f"byte {pos} flipped to non-ASCII", fname + ("*",), raw=flipped))
    return muts


def targeted_mutations(name: str, data: dict) -> list[Mutation]:
    """The inconsistent-but-well-typed cases of issue 15."""
    muts = []
    mesh, flow = data.get("mesh", {}), data.get("flow", {})
    if flow.get("kind") == "poiseuille":
        muts.append(Mutation(name, "[flow] H = 1.5 x mesh H", ("H",),
                             _set(data, ("flow", "H"), 1.5 * mesh["H"]), must_reject=True))
        muts.append(Mutation(name, "[flow] y0 = 1.0", ("y0",),
                             _set(data, ("flow", "y0"), 1.0), must_reject=True))
    if flow.get("kind") == "annular":
        muts.append(Mutation(name, "[flow] R_in outside the mesh", ("R_in", "y0"),
                             _set(data, ("flow", "R_in"), 2 * mesh["y0"] + mesh["H"]),
                             must_reject=True))
    if mesh.get("kind") == "interval":
        muts.append(Mutation(name, "[material] d = 1 m", ("d",),
                             _set(data, ("material", "d"), 1.0), must_reject=True))
        muts.append(Mutation(name, "[material] d = H/2", ("d",),
                             _set(data, ("material", "d"), mesh["H"] / 2), must_reject=True))
    if mesh.get("kind") == "gmsh":
        for target in ("halfpipe.geo", "../../README.md", "nope.msh"):
            p = str((ROOT / "examples" / "meshes" / target).resolve())
            muts.append(Mutation(name, f"[mesh] kind = xdmf, path = {target}",
                                 ("path", Path(target).name),
                                 _set(_set(data, ("mesh", "kind"), "xdmf"), ("mesh", "path"), p),
                                 must_reject=True))
        muts.append(Mutation(name, "[mesh] path = README.md", ("path", "README.md"),
                             _set(data, ("mesh", "path"), str(ROOT / "README.md")),
                             must_reject=True))
    for snes in ("newtonlss", "nonsense"):
        muts.append(Mutation(name, f"snes_type = {snes}", ("snes_type", snes),
                             _set(data, ("solver",), {**data.get("solver", {}),
                                                      "petsc_options": {"snes_type": snes}}),
                             must_reject=True))
    muts.append(Mutation(name, "petsc_options value nan", ("petsc_options", "snes_atol"),
                         _set(data, ("solver",), {**data.get("solver", {}),
                                                  "petsc_options": {"snes_atol": NAN}}),
                         must_reject=True))
    return muts


def all_mutations() -> list[Mutation]:
    rng = random.Random(SEED)
    bases = {p.stem: _base(p) for p in EXAMPLES}
    muts = []
    for p in EXAMPLES:
        data = bases[p.stem]
        others = {k: v for k, v in bases.items() if k != p.stem}
        muts += key_mutations(p.stem, data)
        muts += table_mutations(p.stem, data, others)
        muts += text_mutations(p.stem, p, rng)
        muts += targeted_mutations(p.stem, data)
    return muts


# --- outcomes ----------------------------------------------------------------------


def _numbers(obj, seen=None):
    """Every number reachable in a parsed case (dataclasses, dicts, lists, arrays)."""
    import dataclasses
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, (int, float, np.integer, np.floating)):
        yield float(obj)
    elif isinstance(obj, np.ndarray):
        yield from obj.astype(float).ravel().tolist()
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _numbers(v)
    elif dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _numbers(getattr(obj, f.name))


def _names_it(msg: str, mut: Mutation) -> bool:
    if "*" in mut.names:  # a text mutation that may leave any key wrong
        return True
    return any(n in msg for n in mut.names)


_DOMAINS: dict = {}


def _domain(case):
    key = (case.mesh_kind, repr(sorted(case.mesh_args.items())))
    if key not in _DOMAINS:
        _DOMAINS[key] = case.domain()
    return _DOMAINS[key]


def check_load(mut: Mutation, path: Path):
    """Load and build one mutation; returns (category, detail, case or None) with
    category 'rejected', 'accepted', 'traceback', 'unclear' or 'silent'."""
    try:
        case = load_case(path)
        _ = case.problem(_domain(case))
    except (CaseError, ValueError, OSError) as exc:  # the CLI's one-line errors
        msg = str(exc)
        if "\n" in msg.strip() or not _names_it(msg, mut):
            return "unclear", f"{type(exc).__name__}: {msg}"[:300], None
        return "rejected", msg, None
    except Exception as exc:  # noqa: BLE001 - the CLI would print a traceback
        return "traceback", f"{type(exc).__name__}: {exc}".splitlines()[0][:200], None
    nonfinite = [x for x in _numbers(case.parameters()) if not math.isfinite(x)]
    if nonfinite:
        return "silent", f"accepted non-finite values {nonfinite[:3]}", None
    if mut.must_reject:
        return "silent", "accepted", None
    return "accepted", "", case


# words of the solver's own refusals (no flow can be driven, Newton failed)
PHYSICS_WORDS = ("nothing drives", "did not converge", "jammed", "negative shear rate", "mu_2")


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout(f"solve took more than {SOLVE_SECONDS} s")


def check_result(case, out: Path) -> str:
    """'' if a 1D result is finite and consistent, else what is wrong."""
    summary = json.loads((out / "summary.json").read_text())
    if not summary.get("converged"):
        return "summary: not converged"
    if not all(math.isfinite(x) for x in _numbers(summary.get("info", {}))
               if isinstance(x, float)):
        return "summary: non-finite info"
    if case.mesh_kind != "interval" or not (out / "profile.csv").exists():
        return ""
    with open(out / "profile.csv") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    cols = {k: np.array([float(r[i]) for r in rows[1:]]) for i, k in enumerate(rows[0])}
    for k, v in cols.items():
        if not np.all(np.isfinite(v)):
            return f"profile: {np.sum(~np.isfinite(v))} non-finite {k}"
    y, g, gb, vel = cols["y"], cols["shear_rate"], cols["local_shear_rate"], cols["velocity"]
    H, y0 = case.mesh_args["H"], case.mesh_args.get("y0", 0.0)
    if not (np.isclose(y.min(), y0, atol=1e-9 * H) and np.isclose(y.max(), y0 + H, atol=1e-9 * H)):
        return f"profile spans [{y.min()}, {y.max()}], the mesh [{y0}, {y0 + H}]"
    # the velocity is the wall velocity at y0 (planar), zero at the fixed outer wall (radial)
    at, v_wall = (np.argmax(y), 0.0) if getattr(case.flow, "radial", False) else \
        (np.argmin(y), case.wall_velocity)
    if not np.isclose(vel[at], v_wall, rtol=1e-9, atol=1e-12):
        return f"velocity at y = {y[at]:g} is {vel[at]:g}, not the wall's {v_wall:g} m/s"
    from nonlocal_fem.fem.forms import Flux, ShearRate
    if all(isinstance(b, ShearRate) or (isinstance(b, Flux) and b.value == 0) for b in case.bcs):
        walls = [b.value for b in case.bcs if isinstance(b, ShearRate)]
        hi = max([gb.max()] + walls)
        lo = min([gb.min()] + walls)
        scale = max(hi, np.abs(g).max(), 1e-300)
        # 2 %: the P1 discrete maximum principle holds up to the consistent mass matrix
        if g.max() > hi + 0.02 * scale or g.min() < lo - 0.02 * scale:
            return (f"shear rate in [{g.min():.4g}, {g.max():.4g}] outside the bounds "
                    f"[{lo:.4g}, {hi:.4g}] of eq. 4")
    return ""


def check_solve(mut: Mutation, path: Path, out: Path, case, capsys):
    from nonlocal_fem.app import cli
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(SOLVE_SECONDS)
    try:
        capsys.readouterr()
        rc = cli.main(["solve", str(path), "--out", str(out)])
    except SystemExit as exc:
        rc = exc.code
    except Exception as exc:  # noqa: BLE001
        return "traceback", f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    err = capsys.readouterr().err
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip() and "warning" not in ln.lower()]
        # a solve-stage refusal names the key, or says why the physics fails
        clear = _names_it(lines[0], mut) if len(lines) == 1 else False
        clear = clear or (len(lines) == 1 and any(w in lines[0] for w in PHYSICS_WORDS))
        if "Traceback" in err or not clear:
            return "unclear", err.strip()[:300]
        return "rejected", lines[0]
    if rc != 0:
        return "traceback", f"exit {rc}: {err.strip()[-300:]}"
    if case is None:
        return "silent", "exit 0 on a case load_case refuses"
    problem = check_result(case, out)
    return ("silent", problem) if problem else ("solved", "")


def _sample(accepted: list, rng: random.Random) -> list:
    """The solve sample: accepted mutations of the 1D cases, plus one coupled case
    (solved with the local law, the fast one), seeded."""
    one_d = [a for a in accepted if a[1].mesh_kind == "interval"]
    coupled = [a for a in accepted if a[1].mesh_kind != "interval" and a[0].case == "chute"
               and isinstance(a[1].flow, dict) and a[1].flow.get("local") is False]
    picks = rng.sample(one_d, min(N_SOLVES, len(one_d)))
    if coupled:
        picks.append(rng.choice(coupled))
    return picks


def test_fuzzed_case_files(tmp_path, capsys):
    muts = all_mutations()
    assert len(muts) > 900, len(muts)
    counts: dict[str, int] = {}
    bad: list[str] = []
    accepted, rejected, log = [], [], []
    for i, mut in enumerate(muts):
        path = mut.write(tmp_path / f"m{i}")
        cat, detail, case = check_load(mut, path)
        log.append(f"load {cat}: {mut!r}: {detail}")
        counts[cat] = counts.get(cat, 0) + 1
        if cat in ("traceback", "unclear", "silent"):
            bad.append(f"load {cat}: {mut!r}: {detail}")
        elif cat == "accepted" and mut.solve_ok:
            accepted.append((mut, case, path))
        elif cat == "rejected":
            rejected.append((mut, path))
    rng = random.Random(SEED + 1)
    # the CLI on refused cases: exit 2, one line naming the key (no mesh is built)
    for j, (mut, path) in enumerate(rng.sample(rejected, min(N_CLI_REJECTED, len(rejected)))):
        cat, detail = check_solve(mut, path, tmp_path / f"rejected{j}", None, capsys)
        log.append(f"cli {cat}: {mut!r}: {detail}")
        counts["cli " + cat] = counts.get("cli " + cat, 0) + 1
        if cat != "rejected" or not _names_it(detail, mut):
            bad.append(f"cli {cat}: {mut!r}: {detail}")
    for j, (mut, case, path) in enumerate(_sample(accepted, rng)):
        if mut.case == "chute":
            data = tomllib.loads(path.read_text())
            data["flow"]["local"] = True
            path.write_text(dumps(data))
            case = load_case(path)
        cat, detail = check_solve(mut, path, tmp_path / f"out{j}", case, capsys)
        log.append(f"solve {cat}: {mut!r}: {detail}")
        counts["solve " + cat] = counts.get("solve " + cat, 0) + 1
        if cat in ("traceback", "unclear", "silent"):
            bad.append(f"solve {cat}: {mut!r}: {detail}")
    summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    if os.environ.get("FUZZ_LOG"):  # every outcome, one a line
        Path(os.environ["FUZZ_LOG"]).write_text("\n".join(log) + "\n")
    with capsys.disabled():
        print(f"\nfuzz (seed {SEED}): {len(muts)} mutations: {summary}")
    assert not bad, f"{len(bad)} bad outcomes ({summary}):\n" + "\n".join(bad)
