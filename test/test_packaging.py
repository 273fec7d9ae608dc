"""Packaging that a ROS or pip user's tools understand (issue 13, item 3).

- **rosdep.** rosdep cannot reach its index from this machine, so its check is done here against copies
  of the entries it would read (`test/data/rosdep/`, sources in SOURCES.md there): every `<*depend>` of
  package.xml is a ROS package released in Jazzy or a rosdep key that resolves on Jazzy's Ubuntu.
- **Declared dependencies.** Every third-party module the package imports belongs to a distribution in
  setup.py's `install_requires`; each of those is in package.xml under its rosdep key, or, where
  rosdistro has none, named in the README's workspace section; every package.xml key is one of them.
- **Ranges.** `install_requires` are compatible ranges (a lower and an upper bound) that hold the exact
  pins of requirements.txt; the version is package.xml's everywhere.
- **A non-editable install works.** The wheel that `pip install .` would build is built and installed,
  not editable, into a fresh venv that sees the pinned dependencies of this one through a `.pth` path
  (the full set is 5.7 GB, so they are shared, not reinstalled). Its requirements must resolve there,
  and from a folder outside the checkout, `tyre --version`, `tyre mf` (with the default tyre from the
  installed share, checked against MFeval), `tyre bag info` and `tyre train --help` must run.
"""
from __future__ import annotations

import ast
import csv
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

import tyre_node

from _paths import BAGS, DATA, MFEVAL, REPO

ROSDEP = yaml.safe_load((DATA / "rosdep" / "python.yaml").read_text())
JAZZY = yaml.safe_load((DATA / "rosdep" / "jazzy_distribution.yaml").read_text())
JAZZY_UBUNTU = "noble"
# pip distribution -> rosdep key, for the dependencies that have one (rosdep/python.yaml)
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "pyyaml": "python3-yaml", "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm", "scipy": "python3-scipy", "pytest": "python3-pytest",
    "pytest-timeout": "python3-pytest-timeout", "hypothesis": "python3-hypothesis", "psutil": "python3-psutil",
}
# no key in rosdistro (checked in the whole file: test/data/rosdep/SOURCES.md): pip, documented in the README
NO_ROSDEP_KEY = {"torch", "safetensors", "mcap", "mcap-ros2-support", "zstandard", "lz4", "rosbags", "numba"}
# what setup.py needs to build the wheel
SOURCES = ("setup.py", "setup.cfg", "package.xml", "resource", "tyre_node", "config", "msg_defs")


def _package_xml() -> ET.Element:
    return ET.parse(REPO / "package.xml").getroot()  # noqa: S314 — the repository's own manifest


def _depends(*tags: str) -> list[str]:
    return [e.text.strip() for tag in tags for e in _package_xml().iter(tag)]


def _setup_list(name: str) -> list[str]:
    """A list literal assigned at the top level of setup.py (read, not executed)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return list(ast.literal_eval(node.value))
    raise AssertionError(f"setup.py has no {name} = [...]")


def _pins() -> dict[str, str]:
    pins = {}
    for line in (REPO / "requirements.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            req = Requirement(line)
            (spec,) = req.specifier
            assert spec.operator == "==", f"requirements.txt pins exactly: {line}"
            pins[canonicalize_name(req.name)] = spec.version
    return pins


def _ros_package(dist: str) -> str | None:
    """ros-std-msgs -> std_msgs (the ROS wheels repackage one ROS package each)."""
    return dist[4:].replace("-", "_") if dist.startswith("ros-") else None


def _jazzy_packages() -> set[str]:
    names = set()
    for repo, entry in JAZZY["repositories"].items():
        names.update(entry.get("release", {}).get("packages", [repo]))
    return names


def _resolves_on_jazzy_ubuntu(key: str) -> bool:
    rule = ROSDEP[key].get("ubuntu")
    if isinstance(rule, dict) and not ("packages" in rule or "pip" in rule):
        rule = rule.get(JAZZY_UBUNTU, rule.get("*"))
    return bool(rule)


def _readme_workspace_section() -> str:
    text = (REPO / "README.md").read_text()
    start = text.index("## Using the package in a ROS 2 workspace")
    end = text.index("\n## ", start + 1)
    return text[start:end]


def test_every_package_xml_key_is_a_jazzy_package_or_a_rosdep_key():
    keys = _depends("depend", "build_depend", "exec_depend", "test_depend", "buildtool_depend")
    assert keys, "package.xml declares no dependency"
    jazzy = _jazzy_packages()
    for key in keys:
        if key in jazzy:
            continue
        assert key in ROSDEP, f"{key}: neither a Jazzy package nor a rosdep key (test/data/rosdep/)"
        assert _resolves_on_jazzy_ubuntu(key), f"{key}: rosdep has no Ubuntu {JAZZY_UBUNTU} rule"


def test_the_rosdep_copies_are_what_their_sources_say():
    assert JAZZY["release_platforms"]["ubuntu"] == [JAZZY_UBUNTU]
    assert {"rclpy", "std_msgs", "geometry_msgs", "sensor_msgs", "diagnostic_msgs",
            "rcl_interfaces", "builtin_interfaces", "rosgraph_msgs"} <= _jazzy_packages()
    assert set(ROSDEP) == set(ROSDEP_KEYS.values())
    assert ROSDEP["python3-numpy"]["ubuntu"] == ["python3-numpy"]


@pytest.mark.parametrize("listing, tags", [("INSTALL_REQUIRES", ("exec_depend", "depend")),
                                           ("TESTS_REQUIRE", ("test_depend", "depend"))])
def test_setup_requirements_and_package_xml_declare_the_same_dependencies(listing, tags):
    declared = set(_depends(*tags))
    expected, documented = set(), _readme_workspace_section()
    for line in _setup_list(listing):
        dist = canonicalize_name(Requirement(line).name)
        ros = _ros_package(dist)
        if ros is not None:
            expected.add(ros)
        elif dist in ROSDEP_KEYS:
            expected.add(ROSDEP_KEYS[dist])
        else:
            assert dist in NO_ROSDEP_KEY, f"{dist}: which rosdep key? (add it to ROSDEP_KEYS or NO_ROSDEP_KEY)"
            assert f"**{dist}**" in documented, f"{dist} has no rosdep key: name it in the README's workspace section"
    assert declared == expected, f"package.xml {sorted(declared)} != setup.py {sorted(expected)}"


@pytest.mark.parametrize("listing", ["INSTALL_REQUIRES", "TESTS_REQUIRE", "LINT_REQUIRE"])
def test_requirements_are_compatible_ranges_holding_the_pins(listing):
    pins = _pins()
    for line in _setup_list(listing):
        req = Requirement(line)
        dist = canonicalize_name(req.name)
        operators = {s.operator for s in req.specifier}
        assert operators & {">=", "~="} and operators & {"<", "~="}, f"{line}: needs a lower and an upper bound"
        assert dist in pins, f"{dist} is required by setup.py but not pinned in requirements.txt"
        assert req.specifier.contains(pins[dist]), f"{line} excludes the pin {dist}=={pins[dist]}"


def _third_party_imports() -> dict[str, str]:
    """top-level module -> first file importing it, for every non-stdlib import in tyre_node/ (lazy ones too)."""
    found: dict[str, str] = {}
    for path in sorted((REPO / "tyre_node").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "tyre_node":
                    found.setdefault(top, str(path.relative_to(REPO)))
    return found


def test_every_imported_library_is_declared():
    declared = {canonicalize_name(Requirement(r).name) for r in _setup_list("INSTALL_REQUIRES")}
    owners = importlib.metadata.packages_distributions()
    imports = _third_party_imports()
    assert {"numpy", "rclpy", "mcap", "yaml"} <= set(imports)  # the scan sees the package's imports
    for module, where in imports.items():
        dists = {canonicalize_name(d) for d in owners.get(module, [])}
        assert dists, f"{where} imports {module}, which no installed distribution provides"
        assert dists & declared, f"{where} imports {module} ({sorted(dists)}): not in setup.py INSTALL_REQUIRES"


def test_one_version_everywhere():
    version = _package_xml().findtext("version")
    assert tyre_node.__version__ == version
    assert importlib.metadata.version("tyre_node") == version  # setup.py reads package.xml


# ---------------------------------------------------------------------------------------------- pip install
@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv holding the built wheel (not editable); the pinned dependencies come from this venv."""
    work = tmp_path_factory.mktemp("pip_install")
    src = work / "src"
    src.mkdir()
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(REPO / name, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(work / "dist"), str(src)])
    (wheel,) = (work / "dist").glob("tyre_node-*.whl")
    venv = work / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip())
    (site / "pinned_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    # --force-reinstall: this venv's editable tyre_node is visible through the .pth; pip leaves it alone
    # (outside the new environment) and installs the wheel into the new venv
    _run([str(python), *pip[1:], "install", "--no-deps", "--no-index", "--force-reinstall", str(wheel)])
    return venv


def _run(command: list[str], **kwargs) -> str:
    kwargs.setdefault("cwd", REPO)
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, **kwargs)
    assert done.returncode == 0, f"{' '.join(command)}\n{done.stdout}\n{done.stderr}"
    return done.stdout


def _user_env() -> dict[str, str]:
    """A user's shell after `pip install .`: no AMENT_PREFIX_PATH pointing at a checkout or this venv."""
    env = dict(os.environ)
    env.pop("AMENT_PREFIX_PATH", None)
    env.pop("PYTHONPATH", None)
    return env


def _tyre(venv: Path, *args: str, stdin: str | None = None, cwd: Path) -> str:
    return _run([str(venv / "bin" / "tyre"), *args], input=stdin, cwd=cwd, env=_user_env())


def test_installed_package_is_the_wheel_with_its_share(installed, tmp_path):
    code = ("import json, tyre_node, tyre_node.resources as r, tyre_node.bag.schema as s; "
            "print(json.dumps([tyre_node.__file__, str(r.package_share()), str(s.msg_defs_dir()), "
            "str(r.default_tir_path()), s.type_hash('geometry_msgs/msg/WrenchStamped')]))")
    module, share, msg_defs, tir, type_hash = json.loads(
        _run([str(installed / "bin" / "python"), "-c", code], cwd=tmp_path, env=_user_env()))
    assert Path(module).is_relative_to(installed) and not Path(module).is_relative_to(REPO)
    assert Path(share) == installed / "share" / "tyre_node"
    assert Path(msg_defs) == installed / "share" / "tyre_node" / "msg_defs"
    assert Path(tir) == installed / "share" / "tyre_node" / "config" / "tyres" / "PacejkaBook_Defaults.tir"
    from tyre_node.bag import schema
    assert type_hash == schema.type_hash("geometry_msgs/msg/WrenchStamped")  # same msg_defs, same hash


def test_installed_requirements_resolve_against_the_pins(installed, tmp_path):
    code = ("import json, importlib.metadata as m; d = m.distribution('tyre_node'); "
            "print(json.dumps([str(d.locate_file('')), d.requires or []]))")
    location, requires = json.loads(_run([str(installed / "bin" / "python"), "-c", code], cwd=tmp_path))
    assert Path(location).is_relative_to(installed)
    runtime = [Requirement(r) for r in requires if "extra ==" not in r]
    assert {canonicalize_name(r.name) for r in runtime} == {
        canonicalize_name(Requirement(r).name) for r in _setup_list("INSTALL_REQUIRES")}
    for req in runtime:  # what pip's resolver checks against the installed distributions
        have = importlib.metadata.version(req.name)
        assert req.specifier.contains(have), f"{req} does not accept the installed {req.name} {have}"


def test_installed_tyre_version(installed, tmp_path):
    assert _tyre(installed, "--version", cwd=tmp_path).strip() == f"tyre_node {_package_xml().findtext('version')}"


def test_installed_tyre_mf_matches_mfeval_with_the_default_tyre(installed, tmp_path):
    with (MFEVAL / "PacejkaBook_Defaults__grid__um111.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh)][::97]  # 11 rows across the grid's sweeps
    columns = ("Fz", "kappa", "alpha", "gamma", "phit", "Vx", "P")
    points = ",".join(columns) + "\n" + "".join(",".join(r[f"in_{c}"] for c in columns) + "\n" for r in rows)
    out = list(csv.DictReader(_tyre(installed, "mf", "-", "-o", "-", stdin=points, cwd=tmp_path).splitlines()))
    assert len(out) == len(rows)
    for ours, ref in zip(out, rows, strict=True):
        for channel in ("Fx", "Fy", "Mz", "My", "Mx"):
            assert float(ours[channel]) == pytest.approx(float(ref[channel]), rel=1e-9, abs=1e-9), channel


def test_installed_tyre_bag_info(installed, tmp_path):
    out = _tyre(installed, "bag", "info", str(BAGS / "talker"), cwd=tmp_path)
    assert re.search(r"^Messages:\s+20$", out, re.M) and "std_msgs/msg/String" in out


def test_installed_tyre_train_help(installed, tmp_path):
    out = _tyre(installed, "train", "--help", cwd=tmp_path)
    assert out.startswith("usage: tyre train") and "--val" in out
