"""Exact, mechanical clean-ups of the specialised `solve` source before it is compiled (kernel.py).

Once the .tir parameters and useMode flags are constants, the pasted-in equation code is full of
``if False:`` branches, ``x = y`` argument bindings, ``1.0 * x`` scale factors (``p.LMUX`` = 1) and
outputs nobody asked for. These passes remove them without changing a single floating-point
operation that reaches a kept output:

- `fold`: constant ``if``/``x if c else y``/comparisons are decided now; ``1.0 * x``, ``x * 1.0``
  and ``x / 1.0`` become ``x`` (exact in IEEE arithmetic, NaN/inf/-0 included);
- `split`: ``a, b = (e1, e2)`` becomes ``a = e1; b = e2`` where that is the same thing;
- `propagate`: a name bound once to a constant, or to another name bound once, is replaced by
  it (CPython then folds the constant sub-expressions, which is what the run-time would compute);
- `eliminate`: statements whose results reach no returned value are dropped (backward liveness;
  loops are kept or dropped whole). `keep_outputs` first cuts the returned tuple to a subset, which
  is how a caller asking only for (Fx, Fy, ...) never pays for the loaded-radius root search.

The equation code is side-effect free, so dropping a dead statement can only drop an exception
(ZeroDivisionError, math domain) the kept outputs never depended on.
"""
from __future__ import annotations

import ast
import math
import operator
from typing import Any

_COMPARE = {ast.Eq: operator.eq, ast.NotEq: operator.ne, ast.Lt: operator.lt, ast.LtE: operator.le,
            ast.Gt: operator.gt, ast.GtE: operator.ge, ast.Is: operator.is_, ast.IsNot: operator.is_not}
_LOOPS = (ast.For, ast.While)


def prepare(func: ast.FunctionDef) -> None:
    """The parameter-independent clean-up (done once, on the inlined source)."""
    func.body = split(fold_statements(func.body))
    propagate(func)


def finish(func: ast.FunctionDef, keep: tuple[int, ...] | None = None) -> None:
    """After the parameters are bound (by a `Fold` subclass, which also folded what it could):
    decide the constant branches, propagate, fold again, and drop the dead code.
    `keep` = indices of the returned tuple to keep (None: all)."""
    if keep is not None:
        keep_outputs(func, keep)
    func.body = split(fold_statements(func.body))
    if propagate(func):
        func.body = fold_statements([Fold().visit(s) for s in func.body])
    version(func)
    if share(func):
        propagate(func)
    func.body = eliminate(func.body, set())


def keep_outputs(func: ast.FunctionDef, keep: tuple[int, ...]) -> None:
    final = func.body[-1]
    if not (isinstance(final, ast.Return) and isinstance(final.value, ast.Tuple)):
        raise ValueError("solve must end in `return (<outputs>)`")
    final.value.elts = [final.value.elts[i] for i in keep]


# -- fold -------------------------------------------------------------------------------------

def _constant(node: ast.AST) -> tuple[bool, Any]:
    if isinstance(node, ast.Constant):
        return True, node.value
    return False, None


class Fold(ast.NodeTransformer):
    """Bottom-up constant folding (see the module docstring); subclasses add rewrites."""

    def visit_Compare(self, node: ast.Compare) -> ast.AST:
        self.generic_visit(node)
        if len(node.ops) == 1 and type(node.ops[0]) in _COMPARE:
            (left_known, left), (right_known, right) = _constant(node.left), _constant(node.comparators[0])
            if left_known and right_known:
                return ast.copy_location(ast.Constant(_COMPARE[type(node.ops[0])](left, right)), node)
        return node

    def visit_UnaryOp(self, node: ast.UnaryOp) -> ast.AST:
        self.generic_visit(node)
        known, value = _constant(node.operand)
        if known and isinstance(node.op, ast.Not):
            return ast.copy_location(ast.Constant(not value), node)
        return node

    def visit_BoolOp(self, node: ast.BoolOp) -> ast.AST:
        self.generic_visit(node)
        values = []
        for item in node.values:
            known, value = _constant(item)
            if known and isinstance(value, bool):
                if value == isinstance(node.op, ast.Or):
                    return ast.copy_location(ast.Constant(value), node)  # decided
                continue  # True in an `and` / False in an `or` changes nothing
            values.append(item)
        if not values:
            return ast.copy_location(ast.Constant(isinstance(node.op, ast.And)), node)
        if len(values) == 1 and len(node.values) > 1:
            # only when the dropped operands were booleans: `a and True` is a, for a bool a
            return values[0] if _is_comparison(values[0]) else node
        node.values = values
        return node

    def visit_IfExp(self, node: ast.IfExp) -> ast.AST:
        self.generic_visit(node)
        known, value = _constant(node.test)
        if known and isinstance(value, bool):
            return node.body if value else node.orelse
        return node

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        return self.fold_binop(node)

    @staticmethod
    def fold_binop(node: ast.BinOp) -> ast.AST:
        (left_known, left), (right_known, right) = _constant(node.left), _constant(node.right)
        if left_known and right_known and type(node.op) in _ARITHMETIC and _is_number(left) and _is_number(right):
            try:  # what the run-time would compute: both operands are python numbers on both paths
                return ast.copy_location(ast.Constant(_ARITHMETIC[type(node.op)](left, right)), node)
            except (ArithmeticError, ValueError):
                return node
        if _is_zero(node.right) and isinstance(node.op, ast.Sub) and not _is_int(node.left):
            return node.left  # x - 0.0 is x, -0.0 and NaN included (x + 0.0 is not: -0.0 + 0.0 = 0.0)
        if _is_one(node.right) and isinstance(node.op, (ast.Mult, ast.Div)) and not _is_int(node.left):
            return node.left
        if _is_one(node.left) and isinstance(node.op, ast.Mult) and not _is_int(node.right):
            return node.right
        return node


    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        return self.fold_call(node)

    @staticmethod
    def fold_call(node: ast.Call) -> ast.AST:
        if isinstance(node.func, ast.Name) and node.func.id == "abs" and len(node.args) == 1 and not node.keywords:
            known, value = _constant(node.args[0])
            if known and _is_number(value):
                return ast.copy_location(ast.Constant(abs(value)), node)
        return node


_ARITHMETIC = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def _is_number(value: object) -> bool:
    return type(value) in (float, int)


def _is_zero(node: ast.AST) -> bool:
    return (isinstance(node, ast.Constant) and type(node.value) is float and node.value == 0.0
            and math.copysign(1.0, node.value) > 0.0)  # +0.0 only: x - (-0.0) is x + 0.0


def _is_comparison(node: ast.AST) -> bool:
    return isinstance(node, ast.Compare)


def _is_one(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) is float and node.value == 1.0


def _is_int(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and not isinstance(node.value, float)


def fold_statements(body: list[ast.stmt]) -> list[ast.stmt]:
    """Splice the taken branch of ``if <constant>:`` and drop bare expression statements."""
    result: list[ast.stmt] = []
    for stmt in body:
        if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
            continue  # docstrings
        if isinstance(stmt, (ast.If, ast.For, ast.While)):
            stmt.body = fold_statements(stmt.body) or [ast.Pass()]
            stmt.orelse = fold_statements(stmt.orelse)
        if isinstance(stmt, ast.If):
            known, value = _constant(stmt.test)
            if known and isinstance(value, bool):
                result.extend(s for s in (stmt.body if value else stmt.orelse) if not isinstance(s, ast.Pass))
                continue
        result.append(stmt)
    return result


# -- split ------------------------------------------------------------------------------------

def _loads(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}


def _stores(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}


def split(body: list[ast.stmt]) -> list[ast.stmt]:
    """``a, b = (e1, e2)`` -> ``a = e1; b = e2`` and ``a = b = e`` -> ``a = e; b = e`` (e a name or
    constant), where no later element reads an earlier target."""
    result: list[ast.stmt] = []
    for stmt in body:
        if isinstance(stmt, (ast.If, ast.For, ast.While)):
            stmt.body = split(stmt.body)
            stmt.orelse = split(stmt.orelse)
        result.extend(_split_one(stmt))
    return result


def _split_one(stmt: ast.stmt) -> list[ast.stmt]:
    if not isinstance(stmt, ast.Assign):
        return [stmt]
    if len(stmt.targets) > 1:
        if isinstance(stmt.value, (ast.Name, ast.Constant)) and all(isinstance(t, ast.Name) for t in stmt.targets):
            return [ast.Assign(targets=[t], value=stmt.value) for t in stmt.targets]
        return [stmt]
    target, value = stmt.targets[0], stmt.value
    if not (isinstance(target, ast.Tuple) and isinstance(value, ast.Tuple)
            and len(target.elts) == len(value.elts) and all(isinstance(t, ast.Name) for t in target.elts)):
        return [stmt]
    names = [t.id for t in target.elts if isinstance(t, ast.Name)]  # all are (checked above)
    if len(set(names)) != len(names):
        return [stmt]
    for i, element in enumerate(value.elts):
        if _loads(element) & set(names[:i]):
            return [stmt]
    return [ast.Assign(targets=[ast.Name(n, ast.Store())], value=v) for n, v in zip(names, value.elts, strict=True)]


# -- propagate --------------------------------------------------------------------------------

def propagate(func: ast.FunctionDef) -> bool:
    """Replace names bound once (outside loops) to a constant or to a never-rebound name.
    Returns whether anything changed."""
    counts: dict[str, int] = {}
    in_loops: set[str] = set()
    assigns: list[tuple[str, ast.expr]] = []  # (name, value) of each `name = value`
    for node in ast.walk(func):
        if isinstance(node, ast.Name):
            if isinstance(node.ctx, ast.Store):
                counts[node.id] = counts.get(node.id, 0) + 1
        elif isinstance(node, ast.Assign):
            target = node.targets[0]
            if len(node.targets) == 1 and isinstance(target, ast.Name):
                assigns.append((target.id, node.value))
        elif isinstance(node, _LOOPS):
            in_loops |= _stores(node)
    arguments = {a.arg for a in func.args.args}
    mapping: dict[str, ast.Constant | ast.Name] = {}
    for name, value in assigns:
        if counts.get(name) != 1 or name in in_loops or name in arguments:
            continue
        if isinstance(value, ast.Constant):
            mapping[name] = value
        elif isinstance(value, ast.Name) and value.id not in in_loops and counts.get(value.id, 0) == (
                0 if value.id in arguments or value.id not in counts else 1):
            mapping[name] = value
    if not mapping:
        return False
    for name in mapping:
        value, seen = mapping[name], {name}
        while isinstance(value, ast.Name) and value.id in mapping and value.id not in seen:
            seen.add(value.id)
            value = mapping[value.id]
        mapping[name] = value
    _replace_loads(func, mapping)
    return True


def _replace_loads(tree: ast.AST, mapping: dict[str, ast.Constant | ast.Name]) -> None:
    """Every loaded Name in `mapping` -> (a fresh copy of) its value, in place."""
    def substitute(child: object) -> object:
        if isinstance(child, ast.Name) and child.id in mapping and isinstance(child.ctx, ast.Load):
            value = mapping[child.id]
            fresh = ast.Constant(value.value) if isinstance(value, ast.Constant) else ast.Name(value.id, ast.Load())
            return ast.copy_location(fresh, child)
        return child

    for node in ast.walk(tree):
        for field, old in ast.iter_fields(node):
            if isinstance(old, list):
                if any(isinstance(c, ast.Name) for c in old):
                    old[:] = [substitute(c) for c in old]
            elif isinstance(old, ast.Name):
                new = substitute(old)
                if new is not old:
                    setattr(node, field, new)


# -- version, share ---------------------------------------------------------------------------

def version(func: ast.FunctionDef) -> None:
    """Give each top-level re-binding of a name its own name (``Fz``, ``Fz__v1``, ...) where the name
    is bound only by top-level assignments: the straight-line code then binds every name once."""
    nested: set[str] = set()
    for stmt in func.body:
        if isinstance(stmt, ast.Assign):
            nested |= {n.target.id for n in ast.walk(stmt.value) if isinstance(n, ast.NamedExpr)}
        else:
            nested |= _stores(stmt)
    current: dict[str, ast.Constant | ast.Name] = {}
    counter: dict[str, int] = {}
    arguments = {a.arg for a in func.args.args}
    for stmt in func.body:
        if current:
            _replace_loads(stmt, current)
        if isinstance(stmt, ast.Assign):
            for target in stmt.targets:
                for node in ast.walk(target):
                    if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store) and node.id not in nested:
                        base = node.id
                        counter[base] = counter.get(base, -1) + 1
                        if counter[base] > 0 or base in arguments:
                            node.id = f"{base}__v{counter[base] + 1}"
                            current[base] = ast.Name(node.id, ast.Load())


_PURE_CALLS = frozenset({"sin", "cos", "tan", "atan", "acos", "cosh", "acosh", "exp", "sqrt", "log10", "abs", "sign",
                         "sign1", "where", "minimum", "maximum", "cos_atan", "safe_div", "safe_inverse"})


def share(func: ast.FunctionDef) -> bool:
    """``y = e`` ... ``z = e`` -> ``z = y`` when both are top-level, e is pure and every name in it is
    bound once: the same value, computed once. Returns whether anything changed."""
    counts: dict[str, int] = {}
    for node in ast.walk(func):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            counts[node.id] = counts.get(node.id, 0) + 1
    seen: dict[str, str] = {}
    changed = False
    for stmt in func.body:
        if not (isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name)):
            continue
        value = stmt.value
        if isinstance(value, (ast.Name, ast.Constant)) or not _shareable(value, counts):
            continue
        key = ast.dump(value)
        if key in seen:
            stmt.value = ast.Name(seen[key], ast.Load())
            changed = True
        elif counts.get(stmt.targets[0].id) == 1:
            seen[key] = stmt.targets[0].id
    return changed


def _shareable(expr: ast.expr, counts: dict[str, int]) -> bool:
    for node in ast.walk(expr):
        if isinstance(node, ast.Call):
            if not (isinstance(node.func, ast.Name) and node.func.id in _PURE_CALLS):
                return False
        elif isinstance(node, ast.NamedExpr):
            return False
        elif isinstance(node, ast.Name) and counts.get(node.id, 0) > 1:
            return False
    return True


# -- eliminate --------------------------------------------------------------------------------

def eliminate(body: list[ast.stmt], live_out: set[str]) -> list[ast.stmt]:
    """Drop statements whose stores are dead; `live_out` = names read after `body`."""
    live = set(live_out)
    kept: list[ast.stmt] = []
    for stmt in reversed(body):
        if isinstance(stmt, ast.Return):
            live = _loads(stmt)
            kept.append(stmt)
        elif isinstance(stmt, ast.If):
            stmt.body = eliminate(stmt.body, live)
            stmt.orelse = eliminate(stmt.orelse, live)
            if not stmt.body and not stmt.orelse:
                continue
            live = _live_in(stmt.body, live) | _live_in(stmt.orelse, live) | _loads(stmt.test)
            stmt.body = stmt.body or [ast.Pass()]
            kept.append(stmt)
        elif isinstance(stmt, _LOOPS):
            if not (_stores(stmt) & live):
                continue
            live = live | _loads(stmt)  # conservative: a loop is kept whole
            kept.append(stmt)
        elif isinstance(stmt, (ast.Assign, ast.AugAssign, ast.AnnAssign)):
            targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
            stored = set().union(*(_stores(t) for t in targets))
            if not (stored & live):
                continue
            value = stmt.value if stmt.value is not None else ast.Constant(None)  # `x: T` has no value
            walrus = {n.target.id for n in ast.walk(value) if isinstance(n, ast.NamedExpr)}
            live = (live - stored) | (_loads(stmt) - walrus)
            if isinstance(stmt, ast.AugAssign):
                live |= stored
            kept.append(stmt)
        elif isinstance(stmt, ast.Pass):
            continue
        else:  # anything else (an expression with a call, break, raise): keep, and its reads are live
            live = live | _loads(stmt)
            kept.append(stmt)
    kept.reverse()
    return kept


def _live_in(body: list[ast.stmt], live_out: set[str]) -> set[str]:
    """Names read by `body` before being written, plus `live_out` names it may leave untouched."""
    live = set(live_out)
    for stmt in reversed(body):
        if isinstance(stmt, ast.If):
            live = _live_in(stmt.body, live) | _live_in(stmt.orelse, live) | _loads(stmt.test)
        elif isinstance(stmt, _LOOPS):
            live = live | _loads(stmt)
        elif isinstance(stmt, ast.Assign):
            walrus = {n.target.id for n in ast.walk(stmt.value) if isinstance(n, ast.NamedExpr)}
            live = (live - set().union(*(_stores(t) for t in stmt.targets))) | (_loads(stmt) - walrus)
        else:
            live = live | _loads(stmt)
    return live
