"""Security of the package (issue 8): no unpickling, no eval/exec on data, no shell, safe YAML.

The source scan is ruff's (`make lint`, configured in pyproject.toml): bandit's S rules (S102 exec,
S307 eval, S301/S302 pickle/marshal calls, S506 yaml.load with an unsafe Loader, S602/S605 shells,
S603 every subprocess call reviewed) and banned APIs (TID251: pickle and its kin, torch.load,
numpy.load, yaml.unsafe_load/full_load, os.popen, ...). This file checks

- that the project's configuration flags each dangerous pattern in a planted file, run through the
  pinned ruff, and leaves safe look-alikes alone: weakening the configuration fails here;
- that the package passes those rules, so `make test` alone also enforces them;
- the two patterns ruff 0.17 has no rule for, by a small `ast` scan: the builtin ``compile`` (a code
  object runs without exec, through types.FunctionType) and a dynamic import of an unpickling module
  by its name (``importlib.import_module("pickle")``); banned-api matches neither (tried: it sees
  only an explicit ``builtins.compile``);
- behaviour: every YAML reader of the package refuses a hostile document without running it.
  (Checkpoints: test_fusion_checkpoint.py and test_fuzz_checkpoint.py prove pickles are never loaded.)
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tyre_node.bag import metadata_yaml, qos
from tyre_node.core.params import ConfigError
from tyre_node.core.profiles import read_profile

REPO = Path(__file__).resolve().parent.parent
PACKAGE_DIR = REPO / "tyre_node"
CONFIG = REPO / "pyproject.toml"
SECURITY_RULES = "S,TID251"


def ruff_findings(*paths: Path, select: str | None = None) -> list[tuple[str, str, int]]:
    """(file name, code, line) of every finding of the project's ruff configuration."""
    cmd = [sys.executable, "-m", "ruff", "check", "--config", str(CONFIG), "--no-cache", "--output-format", "json"]
    cmd += ["--select", select] if select else []
    done = subprocess.run([*cmd, *map(str, paths)], capture_output=True, text=True, timeout=120)
    assert done.returncode in (0, 1), done.stderr
    return [(Path(d["filename"]).name, d["code"], d["location"]["row"]) for d in json.loads(done.stdout)]


# ====================================================================== ruff's rules, on the package
def test_package_passes_the_security_rules() -> None:
    assert ruff_findings(PACKAGE_DIR, select=SECURITY_RULES) == []


# (source, the code that must flag it, line); run with the configuration's own rule selection
PLANTED: list[tuple[str, str, int]] = [
    ("import pickle\n", "TID251", 1),
    ("import cPickle as cp\n", "TID251", 1),
    ("from pickle import loads\n", "TID251", 1),
    ("import dill\n", "TID251", 1),
    ("import shelve\n", "TID251", 1),
    ("from joblib import load\n", "TID251", 1),
    ("import pandas as pd\nx = pd.read_pickle('f')\n", "S301", 2),
    ("import marshal\ncode = marshal.loads(blob)\n", "S302", 2),
    ("import torch\nsd = torch.load('ckpt.pt')\n", "TID251", 2),
    ("import torch\nsd = torch.load('ckpt.pt', weights_only=False)\n", "TID251", 2),
    ("from torch import load\nsd = load(path)\n", "TID251", 1),
    ("import torch as T\ndef f(flag):\n    return T.serialization.load(p, weights_only=flag)\n", "TID251", 3),
    ("import numpy as np\na = np.load('a.npy', allow_pickle=True)\n", "TID251", 2),
    ("from numpy import load\na = load(f, **options)\n", "TID251", 1),
    ("import numpy\na = numpy.lib.format.read_array(f, allow_pickle=ok)\n", "TID251", 2),
    ("import yaml\nd = yaml.load(text)\n", "S506", 2),
    ("import yaml\nd = yaml.load(text, Loader=yaml.Loader)\n", "S506", 2),
    ("import yaml\nd = yaml.load(text, yaml.FullLoader)\n", "S506", 2),
    ("import yaml\nd = yaml.unsafe_load(text)\n", "TID251", 2),
    ("import yaml\nd = list(yaml.full_load_all(text))\n", "TID251", 2),
    ("from yaml import load, UnsafeLoader\nd = load(text, Loader=UnsafeLoader)\n", "S506", 2),
    ("import yaml\nclass L(yaml.UnsafeLoader):\n    pass\nd = yaml.load(t, Loader=L)\n", "S506", 4),
    ("def f(text):\n    return eval(text)\n", "S307", 2),
    ("exec(open('x.py').read())\n", "S102", 1),
    ("import builtins\nbuiltins.exec(code)\n", "S102", 2),
    ("import subprocess\nsubprocess.run(cmd, shell=True)\n", "S602", 2),
    ("import subprocess as sp\nsp.Popen(f'ls {user}', shell=1)\n", "S602", 2),
    ("from subprocess import check_output\ncheck_output(c, shell=use_shell)\n", "S603", 2),
    ("import subprocess\nsubprocess.call(cmd, **opts)\n", "S603", 2),
    ("import os\nos.system('rm ' + name)\n", "S605", 2),
    ("from os import popen\npopen(cmd)\n", "S605", 2),
    ("import subprocess\nout = subprocess.getoutput(cmd)\n", "S605", 2),
    ("import asyncio\nasync def f():\n    await asyncio.create_subprocess_shell(c)\n", "TID251", 3),
]

SAFE: list[str] = [
    "import yaml\nd = yaml.safe_load(text)\n",
    "import yaml\nd = yaml.load(text, Loader=yaml.SafeLoader)\n",
    "import yaml\nd = yaml.load_all(text, yaml.CSafeLoader)\n",
    "from yaml import SafeLoader, load\nd = load(text, Loader=SafeLoader)\n",
    "import subprocess, sys\nsubprocess.run([sys.executable, '-c', 'pass'], check=True)\n",
    "import subprocess, sys\nsubprocess.Popen([sys.executable, '-V'], shell=False)\n",
    "import re\nr = re.compile(pattern)\n",
    "def f(model):\n    model.eval()\n    return model\n",
    "import ast\nt = ast.parse(text, mode='eval')\n",
    "import importlib\nm = importlib.import_module(name)\n",
    "import json\nd = json.loads(text)\n",
    "from safetensors.numpy import load_file\nw = load_file(path)\n",
]


def _plant(tmp_path: Path, sources: list[str]) -> list[Path]:
    """Each source as its own module of a package-like folder (product code: no test relaxations)."""
    folder = tmp_path / "tyre_node" / "planted"
    folder.mkdir(parents=True)
    paths = [folder / f"case_{i}.py" for i in range(len(sources))]
    for path, source in zip(paths, sources, strict=True):
        path.write_text(source)
    return paths


def test_ruff_flags_every_planted_violation(tmp_path: Path) -> None:
    paths = _plant(tmp_path, [source for source, _, _ in PLANTED])
    found = set(ruff_findings(*paths))  # one ruff run for all cases: the whole list costs ~50 ms
    missed = [f"{source!r}: expected {code} at line {line}"
              for path, (source, code, line) in zip(paths, PLANTED, strict=True)
              if (path.name, code, line) not in found]
    assert not missed, "the ruff configuration no longer flags:\n  " + "\n  ".join(missed)


def test_ruff_leaves_safe_look_alikes_alone(tmp_path: Path) -> None:
    paths = _plant(tmp_path, SAFE)
    assert ruff_findings(*paths, select=SECURITY_RULES) == []


# ====================================================================== what ruff has no rule for
UNPICKLING_MODULES = frozenset({"pickle", "_pickle", "cPickle", "dill", "cloudpickle", "shelve",
                                "joblib", "jsonpickle", "marshal"})
DYNAMIC_IMPORTS = frozenset({"importlib.import_module", "__import__", "builtins.__import__"})
COMPILE = frozenset({"compile", "builtins.compile"})

# (path inside the repo, enclosing function) -> (count, why it is safe). Reviewed by hand. Empty: the
# one entry, kernel.py's compile() of the equation source, went with the AST kernel (issue 17: numba
# compiles the equations now).
ALLOWED_COMPILE: dict[tuple[str, str], tuple[int, str]] = {}


def _qualified(node: ast.AST, aliases: dict[str, str]) -> str | None:
    if isinstance(node, ast.Name):
        return aliases.get(node.id, node.id)
    if isinstance(node, ast.Attribute):
        base = _qualified(node.value, aliases)
        return None if base is None else f"{base}.{node.attr}"
    return None


def scan_source(source: str, path: str) -> list[tuple[str, str, int, str]]:
    """(path, enclosing function, line, rule) of each compile() call and dynamic import of an unpickler."""
    tree = ast.parse(source, filename=path)
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            aliases.update({a.asname or a.name.split(".")[0]: a.name if a.asname else a.name.split(".")[0]
                            for a in node.names})
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            aliases.update({a.asname or a.name: f"{node.module}.{a.name}" for a in node.names})
    findings = []

    def visit(node: ast.AST, scope: str) -> None:
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else scope
            if isinstance(child, ast.Call):
                name = _qualified(child.func, aliases)
                first = child.args[0] if child.args else None
                if name in COMPILE:
                    findings.append((path, scope, child.lineno, "compile"))
                elif (name in DYNAMIC_IMPORTS and isinstance(first, ast.Constant)
                      and str(first.value).split(".")[0] in UNPICKLING_MODULES):
                    findings.append((path, scope, child.lineno, "unpickle-import"))
            visit(child, inner)

    visit(tree, "<module>")
    return findings


def unexplained(findings: list[tuple[str, str, int, str]],
                allowed: dict[tuple[str, str], tuple[int, str]] = ALLOWED_COMPILE) -> list[str]:
    """Findings not allowed, and allowed entries whose count no longer matches (a stale or grown entry)."""
    problems = [f"{p}:{line} in {fn}: {rule}" for p, fn, line, rule in findings
                if rule != "compile" or (p, fn) not in allowed]
    for (path, function), (count, _why) in allowed.items():
        found = sum(1 for p, fn, _, rule in findings if (p, fn, rule) == (path, function, "compile"))
        if found != count:
            problems.append(f"allow-list entry {path}:{function} expects {count} compile(), the source has {found}")
    return problems


def test_package_has_no_unreviewed_compile_or_dynamic_unpickler_import() -> None:
    files = sorted(p for p in PACKAGE_DIR.rglob("*.py") if "__pycache__" not in p.parts)
    assert len(files) >= 20, f"only {len(files)} .py files under {PACKAGE_DIR}: wrong folder?"
    findings = [f for file in files
                for f in scan_source(file.read_text(encoding="utf-8"), file.relative_to(REPO).as_posix())]
    problems = unexplained(findings)
    assert not problems, "unreviewed code execution in the package:\n  " + "\n  ".join(problems)


@pytest.mark.parametrize("source, rule, line", [
    ("c = compile(src, 'f', 'exec')\n", "compile", 1),
    ("import builtins as b\ndef f(src):\n    return b.compile(src, 'f', 'eval')\n", "compile", 3),
    ("import importlib\nm = importlib.import_module('pickle')\n", "unpickle-import", 2),
    ("from importlib import import_module as im\nm = im('dill.settings')\n", "unpickle-import", 2),
    ("m = __import__('_pickle')\n", "unpickle-import", 1),
])
def test_scan_flags_what_ruff_cannot(source: str, rule: str, line: int) -> None:
    findings = scan_source(source, "tyre_node/planted.py")
    assert [(f[3], f[2]) for f in findings] == [(rule, line)]
    assert unexplained(findings), "a planted finding must fail the package check"


def test_scan_passes_look_alikes_and_checks_its_allow_list() -> None:
    assert scan_source("import re\nr = re.compile(p)\nimport importlib\nm = importlib.import_module(n)\n",
                       "x.py") == []
    kernel = "tyre_node/physics/mf/kernel.py"
    assert scan_source((REPO / kernel).read_text(encoding="utf-8"), kernel) == []  # numba, no compile()
    planted = [("tyre_node/x.py", "f", 3, "compile"), ("tyre_node/x.py", "f", 9, "compile")]
    allowed = {("tyre_node/x.py", "f"): (1, "reviewed")}
    assert unexplained(planted[:1], allowed) == []
    assert "expects 1" in unexplained(planted, allowed)[0]  # grew
    assert "expects 1" in unexplained([], allowed)[0]  # vanished


# ====================================================================== behaviour: hostile YAML
def _hostile_yaml(marker: Path) -> str:
    """A document that creates `marker` when a full/unsafe loader constructs it."""
    return f"!!python/object/apply:os.mkdir [{json.dumps(str(marker))}]\n"


def test_the_hostile_document_does_run_under_an_unsafe_loader(tmp_path: Path) -> None:
    """The sentinel works: were a reader below unsafe, its test would notice."""
    marker = tmp_path / "ran"
    yaml.unsafe_load(_hostile_yaml(marker))  # noqa: TID251 — proves the payload is live, on our own text
    assert marker.exists()


def test_bag_metadata_reader_refuses_hostile_yaml(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    (tmp_path / metadata_yaml.FILE_NAME).write_text("rosbag2_bagfile_information:\n  x: " + _hostile_yaml(marker))
    with pytest.raises(ValueError, match="not valid YAML"):
        metadata_yaml.read(tmp_path)
    assert not marker.exists()


def test_qos_profile_text_refuses_hostile_yaml(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    with pytest.raises(ValueError, match="not a list of QoS profiles"):
        qos.v8_to_v9("- " + _hostile_yaml(marker))
    assert not marker.exists()


def test_parameter_profile_reader_refuses_hostile_yaml(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    profile = tmp_path / "profile.yaml"
    profile.write_text("/**:\n  ros__parameters:\n    tir: " + _hostile_yaml(marker))
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_profile(profile)
    assert not marker.exists()
