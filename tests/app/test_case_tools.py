"""The case file as a tool: ``nonlocal-fem new KIND`` (templates from the schema that
validates), ``--set table.key=value`` overrides, ``[params] from = "params.toml"``."""

import json
import os
import re
import tomllib
from pathlib import Path

import pytest

from nonlocal_fem.app import schema
from nonlocal_fem.app.case import apply_overrides, load_case, parse_case
from nonlocal_fem.app.cli import main
from nonlocal_fem.errors import CaseError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
KINDS = list(schema.TEMPLATES)


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nonlocal-fem: error: "), err
    return err[0]


# --- nonlocal-fem new ------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_every_template_checks_unchanged(kind, tmp_path, capsys):
    out = tmp_path / f"{kind}.toml"
    assert main(["new", kind, "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    assert capsys.readouterr().out.strip().startswith(f"{out}: ok (")


@pytest.mark.parametrize("kind", KINDS)
def test_template_documents_every_key_and_its_defaults_are_valid(kind):
    text = schema.template(kind)
    data = tomllib.loads(text)
    flow = data["flow"]["kind"]
    tables = {"mesh": data["mesh"]["kind"], "material": None, "law": data["law"]["kind"],
              "closure": data["closure"]["kind"], "flow": flow, "output": None,
              "solver": "anti-plane" if flow == "anti-plane" else None}
    for table, kind_ in tables.items():
        for key in schema.keys(table, kind_):
            # every key is described (name: meaning ...; allowed ... or its type; default)
            assert re.search(rf"^# {key.name}: .+", text, re.M), (table, key.name)
    lines = text.splitlines()
    commented = [i for i, ln in enumerate(lines) if re.match(r"^# \w+ = (?!\.\.\.)", ln)
                 and not ln.startswith("# from = ")]
    assert commented, "a template with no optional key left at its default"
    for i in commented:                  # uncommenting a default keeps the case valid
        edited = lines[:i] + [lines[i][2:]] + lines[i + 1:]
        parse_case(tomllib.loads("\n".join(edited)))


def test_template_keys_carry_units_and_ranges():
    text = schema.template("poiseuille")
    assert re.search(r"^# P: .*\[Pa\].*allowed: a number in \[1e-06, 1e\+10\] Pa; required",
                     text, re.M)
    assert re.search(r"^# n: .*allowed: an integer in \[1, 1e\+07\]", text, re.M)
    assert "# [params]" in text and '# from = "params.toml"' in text


def test_string_options_list_their_choices():
    from nonlocal_fem.fem.mesh import CELL_KINDS, DIAGONALS, rectangle
    allowed = {k.name: k.allowed for k in schema.parameters(rectangle)}
    for key, choices in (("cell", CELL_KINDS), ("diagonal", DIAGONALS)):
        assert allowed[key].startswith("one of ") and all(f'"{c}"' in allowed[key] for c in choices)


def test_new_refuses_to_overwrite_and_writes_to_stdout(tmp_path, capsys):
    out = tmp_path / "case.toml"
    out.write_text("mine")
    assert main(["new", "poiseuille", "--out", str(out)]) == 2
    assert "exists" in _error(capsys) and out.read_text() == "mine"
    assert main(["new", "chute"]) == 0
    assert tomllib.loads(capsys.readouterr().out)["flow"]["kind"] == "anti-plane"
    with pytest.raises(SystemExit) as stop:
        main(["new", "couette"])
    assert stop.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_new_into_a_missing_folder_is_one_line(tmp_path, capsys):
    assert main(["new", "incline", "--out", str(tmp_path / "no" / "case.toml")]) == 2
    assert "cannot write" in _error(capsys)


# --- --set -----------------------------------------------------------------------------


def test_set_overrides_are_toml_values_and_recorded(tmp_path, capsys):
    out = tmp_path / "pois"
    assert main(["solve", str(EXAMPLES / "poiseuille.toml"), "--out", str(out), "--quiet",
                 "--set", "flow.H=0.05", "--set", "mesh.H=0.05", "--set", "mesh.n=100",
                 "--set", 'closure.kind="constant"', "--set", "closure.ell=0.003",
                 "--set", "bc.2.value=30"]) == 0
    assert capsys.readouterr().out == ""                       # --quiet
    s = json.loads((out / "summary.json").read_text())
    assert s["parameters"]["overrides"] == {"flow.H": 0.05, "mesh.H": 0.05, "mesh.n": 100,
                                            "closure.kind": "constant", "closure.ell": 0.003,
                                            "bc.2.value": 30}
    assert s["parameters"]["model"]["closure"] == {"type": "ConstantLength", "ell": 0.003}
    assert s["parameters"]["bcs"][1]["value"] == 30.0 and s["parameters"]["mesh"]["n"] == 100


def test_set_reaches_sub_tables():
    data = tomllib.loads((EXAMPLES / "chute.toml").read_text())
    new, applied = apply_overrides(data, ["flow.pressure.weight=1.2e4", "solver.mesh_sequence=[4, 2]",
                                          'solver.petsc_options.ksp_type="cg"'])
    assert new["flow"]["pressure"]["weight"] == 1.2e4 and data["flow"]["pressure"]["weight"] == 13336.0
    assert new["solver"] == {"mesh_sequence": [4, 2], "petsc_options": {"ksp_type": "cg"}}
    assert list(applied) == ["flow.pressure.weight", "solver.mesh_sequence",
                             "solver.petsc_options.ksp_type"]


@pytest.mark.parametrize("item, named", [
    ("flow.Hx=0.05", "unknown key 'Hx' in [flow]; allowed keys: H, P, g, kind, phi, rho, "
                     "wall_velocity, y0"),
    ("flw.H=0.05", "unknown table [flw]; allowed: params, mesh"),
    ("closure.kind=constant", "'constant' is not a TOML value (a string needs quotes"),
    ("flow.H", "expected table.key=value"),
    ("bc.3.value=1", "bc.N.key=value, N the [[bc]] block's number (1 to 2 in this case)"),
    ("bc.1.valu=1", "unknown key 'valu' in [bc #1]; allowed keys: type, value, where"),
    ("solver.degre=2", "unknown key 'degre' in [solver]; allowed keys: continuation_steps, degree"),
    ("flow.pressure.P=1", "[flow] has no sub-table"),   # poiseuille: no pressure table
    ("mesh.H=nan", "H"),
])
def test_bad_set_is_one_line_naming_it(item, named, capsys):
    assert main(["check", str(EXAMPLES / "poiseuille.toml"), "--set", item]) == 2
    line = _error(capsys)
    assert named in line, line


def test_set_kind_drops_the_keys_the_new_kind_does_not_take():
    data = tomllib.loads((EXAMPLES / "poiseuille.toml").read_text())
    new, _ = apply_overrides(data, ['law.kind="jop"'])
    assert new["law"] == {"kind": "jop"}
    parse_case(new)


# --- [params] from ---------------------------------------------------------------------


def _case_with_params(tmp_path, params: Path, drop=("material", "law", "closure"), extra=""):
    text = (EXAMPLES / "poiseuille.toml").read_text()
    for table in drop:                   # cut the tables the calibration gives
        text = re.sub(rf"^\[{table}\]\n(?:(?!\[).*\n)*", "", text, flags=re.M)
    case = tmp_path / "cases" / "pois.toml"
    case.parent.mkdir(exist_ok=True)
    rel = os.path.relpath(params, case.parent)        # relative to the case file
    case.write_text(f'[params]\nfrom = "{rel}"\n\n{extra}' + text)
    return case


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """params.toml as `nonlocal-fem calibrate` writes it (write_params) on a real
    calibration: the bundled DEM dataset (about 15 s)."""
    from nonlocal_fem.calibration.calibrate import calibrate, write_params
    from nonlocal_fem.calibration.validate import bundled_dataset
    data = bundled_dataset()
    if data is None:
        pytest.skip("no DEM dataset bundled")
    runs = sorted(p.parent for p in data.glob("*/metadata.json"))
    out = tmp_path_factory.mktemp("calibration") / "params.toml"
    toml, _ = write_params(calibrate(runs), out)
    return toml


def test_params_from_a_calibration(calibrated, tmp_path):
    written = tomllib.loads(calibrated.read_text())
    case = load_case(_case_with_params(tmp_path, calibrated))
    assert case.model.grain.d == written["material"]["d"]
    assert type(case.model.law).__name__.lower().startswith(written["law"]["kind"])
    for key, value in written["law"].items():
        if key != "kind":
            assert getattr(case.model.law, key) == value
    assert case.model.closure.A == written["closure"]["A"]
    assert case.parameters()["params_from"] == str(calibrated.resolve())
    assert len(case.bcs) == 2            # the case's [[bc]]: the file's other tables are ignored


def test_params_conflicts_and_additions(calibrated, tmp_path, capsys):
    A = tomllib.loads(calibrated.read_text())["closure"]["A"]
    bad = _case_with_params(tmp_path, calibrated, drop=("material", "law"))   # [closure] A = 0.55
    assert main(["check", str(bad)]) == 2
    line = _error(capsys)
    assert f"[closure]: A = 0.55 in the case, but A = {A!r}" in line and "params.toml" in line
    # --set wins over both
    assert main(["check", str(bad), "--set", "closure.A=0.6"]) == 0
    capsys.readouterr()
    added = _case_with_params(tmp_path, calibrated, extra="[closure]\nell_max = 0.01\n\n")
    case = load_case(added)
    assert case.model.closure.ell_max == 0.01 and case.model.closure.A == A


@pytest.mark.parametrize("params, named", [
    ("missing.toml", "does not exist"),
    ("notoml.toml", "is not valid TOML"),
    ("empty.toml", "has none of the tables [material], [law], [closure]"),
])
def test_bad_params_file_is_one_line(params, named, tmp_path, capsys):
    folder = tmp_path / "cal"
    folder.mkdir()
    (folder / "notoml.toml").write_text("[law\n")
    (folder / "empty.toml").write_text("[flow]\nkind = 'x'\n")
    case = _case_with_params(tmp_path, folder / params)
    assert main(["check", str(case)]) == 2
    line = _error(capsys)
    assert named in line and params in line, line


def test_params_table_keys_are_checked():
    data = tomllib.loads((EXAMPLES / "poiseuille.toml").read_text())
    with pytest.raises(CaseError, match=r"\[params\]: unknown key 'form'; allowed keys: from|"
                                        r"\[params\]: unknown key 'form' = "):
        parse_case({**data, "params": {"form": "p.toml"}})
    with pytest.raises(CaseError, match=r"\[params\]: from = 3 must name a calibration file"):
        parse_case({**data, "params": {"from": 3}})
