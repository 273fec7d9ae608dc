"""Security scan of the package source (issue 8): no unpickling, no eval/exec on data, no shell.

Every ``tyre_node/**/*.py`` is parsed with `ast` (not grepped), imports are resolved to the
names they bind (``import numpy as np`` -> ``np.load`` is ``numpy.load``), and each call is
checked against the rules below. Files are untrusted input to the node, so none may reach an
unpickler or the interpreter:

- ``unpickle-import``  importing pickle, _pickle, cPickle, dill, cloudpickle, shelve, joblib or
                       jsonpickle (or pandas.read_pickle / marshal loading);
- ``torch-load``       ``torch.load`` without ``weights_only=True`` (a literal True);
- ``numpy-pickle``     ``numpy.load`` / ``numpy.lib.format.read_array`` with allow_pickle not a
                       literal False, or with ``**kwargs`` that could carry it;
- ``yaml-unsafe``      ``yaml.load``/``load_all`` whose Loader is not SafeLoader/CSafeLoader/
                       BaseLoader/CBaseLoader (or a class of this module deriving from one),
                       and ``yaml.unsafe_load*`` / ``yaml.full_load*``;
- ``eval-exec``        builtin eval/exec/compile on anything but a literal string;
- ``shell``            a ``shell=`` argument that is not a literal False, ``**kwargs`` into a
                       subprocess call, os.system / os.popen / subprocess.getoutput /
                       getstatusoutput / asyncio.create_subprocess_shell.

Reviewed exceptions live in ALLOWED with the reason; each must still match exactly (a stale or
grown entry fails). The scanner itself is tested on planted violations and on safe look-alikes.
"""
from __future__ import annotations

import ast
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE_DIR = REPO / "tyre_node"

UNPICKLING_MODULES = frozenset({"pickle", "_pickle", "cPickle", "dill", "cloudpickle", "shelve",
                                "joblib", "jsonpickle"})
UNPICKLING_CALLS = frozenset({"pandas.read_pickle", "marshal.load", "marshal.loads"})
TORCH_LOADS = frozenset({"torch.load", "torch.serialization.load"})
NUMPY_LOADS = {"numpy.load": 2, "numpy.lib.npyio.load": 2,  # index of allow_pickle if positional
               "numpy.lib.format.read_array": 1}
YAML_LOADS = frozenset({"yaml.load", "yaml.load_all"})
YAML_UNSAFE = frozenset({"yaml.unsafe_load", "yaml.unsafe_load_all", "yaml.full_load", "yaml.full_load_all"})
YAML_SAFE_LOADERS = frozenset({"yaml.SafeLoader", "yaml.CSafeLoader", "yaml.BaseLoader", "yaml.CBaseLoader",
                               "yaml.loader.SafeLoader", "yaml.loader.BaseLoader",
                               "yaml.cyaml.CSafeLoader", "yaml.cyaml.CBaseLoader"})
EVAL_BUILTINS = frozenset({"eval", "exec", "compile", "builtins.eval", "builtins.exec", "builtins.compile"})
SHELL_CALLS = frozenset({"os.system", "os.popen", "subprocess.getoutput", "subprocess.getstatusoutput",
                         "asyncio.create_subprocess_shell"})
SUBPROCESS_CALLS = frozenset({"subprocess.run", "subprocess.Popen", "subprocess.call", "subprocess.check_call",
                              "subprocess.check_output", "asyncio.create_subprocess_exec"})
DYNAMIC_IMPORTS = frozenset({"importlib.import_module", "__import__", "builtins.__import__"})

# (path inside the repo, enclosing function, rule) -> (count, why it is safe). Reviewed by hand.
# (The one entry, kernel.py's compile()+exec() of the equation source, went with the AST kernel:
# numba compiles the equations now, issue 17.)
ALLOWED: dict[tuple[str, str, str], tuple[int, str]] = {}


@dataclass(frozen=True)
class Finding:
    path: str
    line: int
    function: str
    rule: str
    detail: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line} in {self.function}: [{self.rule}] {self.detail}"


def _is_literal(node: ast.AST | None, value: object) -> bool:
    return isinstance(node, ast.Constant) and node.value is value


class _Scanner(ast.NodeVisitor):
    """One module: import aliases first (anywhere in the file), then every call checked."""

    def __init__(self, path: str, tree: ast.Module) -> None:
        self.path = path
        self.findings: list[Finding] = []
        self.aliases: dict[str, str] = {}
        self.scope: list[str] = []
        self.safe_loader_classes: set[str] = set()
        self._collect_imports(tree)
        self._collect_safe_loader_classes(tree)

    # ------------------------------------------------------------------ name resolution
    def _collect_imports(self, tree: ast.Module) -> None:
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.asname:
                        self.aliases[alias.asname] = alias.name
                    else:
                        top = alias.name.split(".")[0]
                        self.aliases[top] = top
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    self.aliases[alias.asname or alias.name] = f"{node.module}.{alias.name}"

    def _collect_safe_loader_classes(self, tree: ast.Module) -> None:
        """Classes of this module deriving (maybe through each other) from a safe yaml loader."""
        classes = [n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]
        grew = True
        while grew:
            grew = False
            for cls in classes:
                if cls.name not in self.safe_loader_classes and any(
                        self._is_safe_loader(base) for base in cls.bases):
                    self.safe_loader_classes.add(cls.name)
                    grew = True

    def qualified(self, node: ast.AST) -> str | None:
        """`np.lib.format.read_array` -> 'numpy.lib.format.read_array'; None if not a plain name."""
        if isinstance(node, ast.Name):
            return self.aliases.get(node.id, node.id)
        if isinstance(node, ast.Attribute):
            base = self.qualified(node.value)
            return None if base is None else f"{base}.{node.attr}"
        return None

    def _is_safe_loader(self, node: ast.AST | None) -> bool:
        if isinstance(node, ast.Name) and node.id in self.safe_loader_classes:
            return True
        return node is not None and self.qualified(node) in YAML_SAFE_LOADERS

    # ------------------------------------------------------------------ traversal
    def report(self, node: ast.AST, rule: str, detail: str) -> None:
        function = ".".join(self.scope) or "<module>"
        self.findings.append(Finding(self.path, getattr(node, "lineno", 0), function, rule, detail))

    def _visit_scope(self, node: ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) -> None:
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _visit_scope

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name.split(".")[0] in UNPICKLING_MODULES:
                self.report(node, "unpickle-import", f"import {alias.name}")

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level or not node.module:
            return
        if node.module.split(".")[0] in UNPICKLING_MODULES:
            self.report(node, "unpickle-import", f"from {node.module} import ...")
        for alias in node.names:
            full = f"{node.module}.{alias.name}"
            if full in UNPICKLING_CALLS or full in YAML_UNSAFE:
                self.report(node, "unpickle-import" if full in UNPICKLING_CALLS else "yaml-unsafe",
                            f"from {node.module} import {alias.name}")

    def visit_Call(self, node: ast.Call) -> None:
        name = self.qualified(node.func)
        self._check_shell_keyword(node, name)
        if name is not None:
            for check in (self._check_unpickling, self._check_torch, self._check_numpy,
                          self._check_yaml, self._check_eval, self._check_shell_calls):
                check(node, name)
        self.generic_visit(node)

    # ------------------------------------------------------------------ rules
    @staticmethod
    def _keyword(node: ast.Call, name: str) -> ast.keyword | None:
        return next((k for k in node.keywords if k.arg == name), None)

    @staticmethod
    def _has_star_kwargs(node: ast.Call) -> bool:
        return any(k.arg is None for k in node.keywords)

    def _check_unpickling(self, node: ast.Call, name: str) -> None:
        if name in UNPICKLING_CALLS or name.split(".")[0] in UNPICKLING_MODULES:
            self.report(node, "unpickle-import", f"{name}(...)")
        if name in DYNAMIC_IMPORTS and node.args and isinstance(node.args[0], ast.Constant) \
                and str(node.args[0].value).split(".")[0] in UNPICKLING_MODULES:
            self.report(node, "unpickle-import", f"{name}({node.args[0].value!r})")

    def _check_torch(self, node: ast.Call, name: str) -> None:
        if name in TORCH_LOADS:
            kw = self._keyword(node, "weights_only")
            if kw is None or not _is_literal(kw.value, True):
                self.report(node, "torch-load", f"{name} without weights_only=True")

    def _check_numpy(self, node: ast.Call, name: str) -> None:
        if name not in NUMPY_LOADS:
            return
        index = NUMPY_LOADS[name]
        kw = self._keyword(node, "allow_pickle")
        value = kw.value if kw is not None else (node.args[index] if len(node.args) > index else None)
        if value is not None and not _is_literal(value, False):
            self.report(node, "numpy-pickle", f"{name} with allow_pickle={ast.unparse(value)}")
        elif self._has_star_kwargs(node):
            self.report(node, "numpy-pickle", f"{name} with **kwargs (allow_pickle unverifiable)")

    def _check_yaml(self, node: ast.Call, name: str) -> None:
        if name in YAML_UNSAFE:
            self.report(node, "yaml-unsafe", f"{name}(...)")
        elif name in YAML_LOADS:
            kw = self._keyword(node, "Loader")
            loader = kw.value if kw is not None else (node.args[1] if len(node.args) > 1 else None)
            if not self._is_safe_loader(loader):
                shown = ast.unparse(loader) if loader is not None else "no Loader"
                self.report(node, "yaml-unsafe", f"{name} with {shown} (use yaml.safe_load)")

    def _check_eval(self, node: ast.Call, name: str) -> None:
        if name in EVAL_BUILTINS:
            first = node.args[0] if node.args else None
            if not (isinstance(first, ast.Constant) and isinstance(first.value, str)):
                self.report(node, "eval-exec", f"{name} on {ast.unparse(first) if first else 'nothing'}")

    def _check_shell_calls(self, node: ast.Call, name: str) -> None:
        if name in SHELL_CALLS:
            self.report(node, "shell", f"{name}(...) runs a shell")
        elif name in SUBPROCESS_CALLS and self._has_star_kwargs(node):
            self.report(node, "shell", f"{name} with **kwargs (shell=False unverifiable)")

    def _check_shell_keyword(self, node: ast.Call, name: str | None) -> None:
        kw = self._keyword(node, "shell")
        if kw is not None and not _is_literal(kw.value, False):
            self.report(node, "shell", f"{name or 'call'} with shell={ast.unparse(kw.value)}")


def scan_source(source: str, path: str) -> list[Finding]:
    """Findings for one module's source; a file that does not parse is itself a finding."""
    try:
        tree = ast.parse(source, filename=path)
    except SyntaxError as exc:
        return [Finding(path, exc.lineno or 0, "<module>", "unparsable", str(exc))]
    scanner = _Scanner(path, tree)
    scanner.visit(tree)
    return scanner.findings


def scan_tree(root: Path, relative_to: Path) -> tuple[list[Finding], int]:
    """(findings, number of files scanned) for every .py below root."""
    findings: list[Finding] = []
    files = sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)
    for file in files:
        findings += scan_source(file.read_text(encoding="utf-8"), file.relative_to(relative_to).as_posix())
    return findings, len(files)


def unexplained(findings: list[Finding],
                allowed: dict[tuple[str, str, str], tuple[int, str]] = ALLOWED) -> list[str]:
    """Problems: findings not allowed, and allowed entries that no longer match their count."""
    groups: dict[tuple[str, str, str], list[Finding]] = {}
    for f in findings:
        groups.setdefault((f.path, f.function, f.rule), []).append(f)
    problems = [str(f) for key, group in groups.items() if key not in allowed for f in group]
    for key, (count, _why) in allowed.items():
        found = len(groups.get(key, []))
        if found != count:
            problems.append(f"allow-list entry {key} expects {count} finding(s), the source has {found}:"
                            + "".join(f"\n    {f}" for f in groups.get(key, [])))
    return problems


def check_package(package_dir: Path, repo: Path) -> int:
    findings, n_files = scan_tree(package_dir, repo)
    problems = unexplained(findings)
    assert not problems, "security scan of the package failed:\n  " + "\n  ".join(problems)
    return n_files


# ====================================================================== the package itself
def test_package_source_has_no_unpickling_eval_or_shell() -> None:
    n_files = check_package(PACKAGE_DIR, REPO)
    assert n_files >= 20, f"only {n_files} .py files scanned under {PACKAGE_DIR}: wrong folder?"


def test_a_planted_violation_in_a_copy_of_the_package_fails_the_check(tmp_path: Path) -> None:
    copy = tmp_path / "tyre_node"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    check_package(copy, tmp_path)  # the clean copy passes
    (copy / "bag" / "_planted.py").write_text(
        '"""planted"""\nimport pickle as p\n\n\ndef read(blob):\n    return p.loads(blob)\n')
    with pytest.raises(AssertionError) as failure:
        check_package(copy, tmp_path)
    text = str(failure.value)
    assert "tyre_node/bag/_planted.py:2 in <module>: [unpickle-import] import pickle" in text
    assert "tyre_node/bag/_planted.py:6 in read: [unpickle-import] pickle.loads(...)" in text


def test_an_allow_list_entry_that_grew_or_vanished_fails(tmp_path: Path) -> None:
    kernel = PACKAGE_DIR / "physics" / "mf" / "kernel.py"
    findings = scan_source(kernel.read_text(encoding="utf-8"), "tyre_node/physics/mf/kernel.py")
    assert not unexplained(findings)  # numba, no exec
    planted = [Finding("tyre_node/x.py", 3, "f", "eval-exec", "x"), Finding("tyre_node/x.py", 9, "f", "eval-exec", "y")]
    allowed = {("tyre_node/x.py", "f", "eval-exec"): (1, "reviewed")}
    assert unexplained(planted[:1], allowed) == []
    assert "expects 1" in unexplained(planted, allowed)[0]  # grew
    assert any("expects 1" in p for p in unexplained([], allowed))  # vanished


# ====================================================================== the scanner on planted code
PLANTED: list[tuple[str, str, int]] = [  # (source, rule, line)
    ("import pickle\n", "unpickle-import", 1),
    ("import cPickle as cp\n", "unpickle-import", 1),
    ("from pickle import loads\n", "unpickle-import", 1),
    ("import dill\n", "unpickle-import", 1),
    ("import shelve\n", "unpickle-import", 1),
    ("from joblib import load\n", "unpickle-import", 1),
    ("import pandas as pd\nx = pd.read_pickle('f')\n", "unpickle-import", 2),
    ("import marshal\ncode = marshal.loads(blob)\n", "unpickle-import", 2),
    ("import importlib\nm = importlib.import_module('pickle')\n", "unpickle-import", 2),
    ("m = __import__('_pickle')\n", "unpickle-import", 1),
    ("import torch\nsd = torch.load('ckpt.pt')\n", "torch-load", 2),
    ("import torch\nsd = torch.load('ckpt.pt', weights_only=False)\n", "torch-load", 2),
    ("from torch import load\nsd = load(path)\n", "torch-load", 2),
    ("import torch as T\ndef f(flag):\n    return T.serialization.load(p, weights_only=flag)\n", "torch-load", 3),
    ("import numpy as np\na = np.load('a.npy', allow_pickle=True)\n", "numpy-pickle", 2),
    ("import numpy as np\na = np.load('a.npy', None, True)\n", "numpy-pickle", 2),
    ("from numpy import load\na = load(f, **options)\n", "numpy-pickle", 2),
    ("import numpy\na = numpy.lib.format.read_array(f, allow_pickle=ok)\n", "numpy-pickle", 2),
    ("import yaml\nd = yaml.load(text)\n", "yaml-unsafe", 2),
    ("import yaml\nd = yaml.load(text, Loader=yaml.Loader)\n", "yaml-unsafe", 2),
    ("import yaml\nd = yaml.load(text, yaml.FullLoader)\n", "yaml-unsafe", 2),
    ("import yaml\nd = yaml.unsafe_load(text)\n", "yaml-unsafe", 2),
    ("import yaml\nd = list(yaml.full_load_all(text))\n", "yaml-unsafe", 2),
    ("from yaml import load, UnsafeLoader\nd = load(text, Loader=UnsafeLoader)\n", "yaml-unsafe", 2),
    ("import yaml\nclass L(yaml.UnsafeLoader):\n    pass\nd = yaml.load(t, Loader=L)\n", "yaml-unsafe", 4),
    ("def f(text):\n    return eval(text)\n", "eval-exec", 2),
    ("exec(open('x.py').read())\n", "eval-exec", 1),
    ("import builtins\nbuiltins.exec(code)\n", "eval-exec", 2),
    ("c = compile(src, 'f', 'exec')\n", "eval-exec", 1),
    ("import subprocess\nsubprocess.run(cmd, shell=True)\n", "shell", 2),
    ("import subprocess as sp\nsp.Popen(f'ls {user}', shell=1)\n", "shell", 2),
    ("from subprocess import check_output\ncheck_output(c, shell=use_shell)\n", "shell", 2),
    ("import subprocess\nsubprocess.call(cmd, **opts)\n", "shell", 2),
    ("import os\nos.system('rm ' + name)\n", "shell", 2),
    ("from os import popen\npopen(cmd)\n", "shell", 2),
    ("import subprocess\nout = subprocess.getoutput(cmd)\n", "shell", 2),
    ("import asyncio\nasync def f():\n    await asyncio.create_subprocess_shell(c)\n", "shell", 3),
    ("def f(:\n", "unparsable", 1),
]


@pytest.mark.parametrize("source, rule, line", PLANTED, ids=[s.splitlines()[-1][:40] for s, _, _ in PLANTED])
def test_scanner_flags_planted_violation_in_a_temp_file(tmp_path: Path, source: str, rule: str,
                                                        line: int) -> None:
    planted = tmp_path / "pkg" / "sub" / "planted.py"
    planted.parent.mkdir(parents=True)
    planted.write_text(source)
    findings, n_files = scan_tree(tmp_path / "pkg", tmp_path)
    assert n_files == 1
    assert (rule, line) in {(f.rule, f.line) for f in findings}, [str(f) for f in findings]
    assert all(f.path == "pkg/sub/planted.py" for f in findings)
    assert unexplained(findings, allowed={}), "a planted violation must fail the package check"


SAFE: list[str] = [
    "import yaml\nd = yaml.safe_load(text)\n",
    "import yaml\nd = yaml.load(text, Loader=yaml.SafeLoader)\n",
    "import yaml\nd = yaml.load_all(text, yaml.CSafeLoader)\n",
    "from yaml import SafeLoader, load\nd = load(text, Loader=SafeLoader)\n",
    "import yaml\nclass L(yaml.SafeLoader):\n    pass\nclass M(L):\n    pass\nd = yaml.load(t, Loader=M)\n",
    "import numpy as np\na = np.load('a.npy')\nb = np.load('b.npy', allow_pickle=False)\n",
    "import torch\nsd = torch.load('ckpt.pt', weights_only=True)\n",
    "import subprocess, sys\nsubprocess.run([sys.executable, '-c', 'pass'], check=True)\n",
    "import subprocess\nsubprocess.Popen(['ls', user_dir], shell=False)\n",
    "import re\nr = re.compile(pattern)\n",
    "def f(model):\n    model.eval()\n    return model\n",
    "import ast\nt = ast.parse(text, mode='eval')\n",
    "x = eval('1 + 2')\n",
    "import importlib\nm = importlib.import_module(name)\n",
    "import json\nd = json.loads(text)\n",
    "from safetensors.numpy import load_file\nw = load_file(path)\n",
]


@pytest.mark.parametrize("source", SAFE, ids=[s.splitlines()[-1][:40] for s in SAFE])
def test_scanner_accepts_safe_look_alikes(source: str) -> None:
    assert scan_source(source, "safe.py") == []
