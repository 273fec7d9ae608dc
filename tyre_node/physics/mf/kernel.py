"""The one-wheel hot path: the Magic Formula equation code compiled for python floats (and,
for output subsets, for numpy arrays).

No formula is written twice. `scalar_solver(params, modes)` takes the *source* of the equation
modules and compiles it again with mechanical rewrites:

- every ``p.NAME`` (a .tir parameter) and ``m.flag`` (a useMode flag) becomes a constant, so the
  compiler folds parameter-only products and drops the branches of other MF versions and modes;
- ``where(c, a, b)`` becomes ``a if c else b`` (the same selection, for one value);
- the math names come from `_xp.SCALAR` (`math`) instead of numpy; ``minimum``, ``maximum``,
  ``cos_atan``, ``sign1``, ``x**2`` and ``any_/all_`` become the equivalent inline expressions;
- the calls from `solve` to the equation functions are pasted in (locals renamed, arguments
  bound in order), which removes the python call overhead.

- `optimise.py` then folds the decided branches, propagates constants and copies, shares
  repeated pure expressions and drops dead code -- all exact; with an output subset (``keep``)
  everything those outputs do not need goes too.

`array_solver` is the same pipeline without the float rewrites: numpy code, bit-identical to
`solver.solve` on every output it returns (tested), used for `evaluate(..., outputs=...)`.

Evaluation order is untouched, so the float results equal `solver.solve` on arrays to rounding
(the tests check 1e-12 over random operating points). Compiling takes 0.1-0.3 s per parameter set,
mode and subset; results are cached.
"""
from __future__ import annotations

import ast
import builtins
import copy
import inspect
import types
from functools import lru_cache

from . import _xp, contact, forces, inputs, moments, radius, relaxation, solver, turnslip
from .optimise import Fold, finish, prepare

EQUATION_MODULES = (inputs, turnslip, forces, moments, radius, contact, relaxation, solver)
_MODE_FLAGS = ("limits", "alpha_star", "turn_slip")


@lru_cache(maxsize=1)
def _module_sources() -> tuple[str, ...]:
    return tuple(inspect.getsource(mod) for mod in EQUATION_MODULES)


def _module_trees() -> list[ast.Module]:
    """The equation modules' code without imports (parsed afresh: cheaper than copying a tree)."""
    trees = []
    for source in _module_sources():
        tree = ast.parse(source)
        tree.body = [node for node in tree.body if not isinstance(node, (ast.Import, ast.ImportFrom))]
        trees.append(tree)
    return trees


def _aliases() -> dict[str, str]:
    """Names under which one equation module imports another's function (``zeta4 as turn_slip_zeta4``)."""
    functions = {id(obj): obj.__name__ for mod in EQUATION_MODULES for obj in vars(mod).values()
                 if isinstance(obj, types.FunctionType) and obj.__module__ == mod.__name__}
    aliases = {}
    for mod in EQUATION_MODULES:
        for name, obj in vars(mod).items():
            if id(obj) in functions and functions[id(obj)] != name:
                aliases[name] = functions[id(obj)]
    return aliases


class _Bind(Fold):
    """``p.NAME`` -> the parameter's value and ``m.flag`` -> the mode flag (both code paths), folded.
    Names in `free` stay ``p.NAME``: read from the `p` passed at run time (a fitter varies them)."""

    def __init__(self, params: object, modes: object, free: frozenset[str] = frozenset()) -> None:
        self.params = params
        self.modes = modes
        self.free = free

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.value, ast.Name) and isinstance(node.ctx, ast.Load):
            if node.value.id == "p" and hasattr(self.params, node.attr) and node.attr not in self.free:
                return ast.copy_location(ast.Constant(getattr(self.params, node.attr)), node)
            if node.value.id == "m" and node.attr in _MODE_FLAGS:
                return ast.copy_location(ast.Constant(getattr(self.modes, node.attr)), node)
        return node


class _Specialise(_Bind):
    """`_Bind` plus the rewrites for python floats (``where`` -> ``if``/``else``, ...)."""

    def __init__(self, params: object, modes: object) -> None:
        super().__init__(params, modes)
        self.temporaries = 0

    def _once(self, node: ast.expr) -> tuple[ast.expr, ast.expr]:
        """(first use, later uses) of an expression that must be evaluated only once."""
        if isinstance(node, (ast.Name, ast.Constant)):
            return node, node
        self.temporaries += 1
        name = f"_t{self.temporaries}"
        return ast.NamedExpr(target=ast.Name(name, ast.Store()), value=node), ast.Name(name, ast.Load())

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        if not isinstance(node.func, ast.Name) or node.keywords:
            return self.fold_call(node)
        name, args = node.func.id, node.args
        if name == "where" and len(args) == 3:
            return ast.copy_location(ast.IfExp(test=args[0], body=args[1], orelse=args[2]), node)
        if name in ("any_", "all_") and len(args) == 1:
            return args[0]  # one value: the condition is its own any/all
        if name == "sign1" and len(args) == 1 and isinstance(args[0], ast.Name):
            x = args[0].id
            return ast.copy_location(_expression(f"(-1.0 if {x} < 0.0 else 1.0)"), node)
        if name in ("minimum", "maximum") and len(args) == 2 and isinstance(args[1], (ast.Name, ast.Constant)):
            # minimum(a, b) -> (b if a > b else a): NaN in a stays NaN, as np.minimum
            first, again = self._once(args[0])
            op = ast.Gt() if name == "minimum" else ast.Lt()
            test = ast.Compare(left=first, ops=[op], comparators=[args[1]])
            return ast.copy_location(ast.IfExp(test=test, body=args[1], orelse=again), node)
        if name == "cos_atan" and len(args) == 1:
            first, again = self._once(args[0])
            square = ast.BinOp(left=first, op=ast.Mult(), right=again)
            root = ast.Call(func=ast.Name("sqrt", ast.Load()),
                            args=[ast.BinOp(left=ast.Constant(1.0), op=ast.Add(), right=square)], keywords=[])
            return ast.copy_location(ast.BinOp(left=ast.Constant(1.0), op=ast.Div(), right=root), node)
        return self.fold_call(node)

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        if (isinstance(node.op, ast.Pow) and isinstance(node.right, ast.Constant) and node.right.value == 2
                and isinstance(node.left, ast.Name)):
            # x*x is the correctly rounded square, as numpy's x**2; float.__pow__ is slower
            square = ast.BinOp(left=node.left, op=ast.Mult(), right=ast.Name(node.left.id, ast.Load()))
            return ast.copy_location(square, node)
        return self.fold_binop(node)


class _Rename(ast.NodeTransformer):
    def __init__(self, mapping: dict[str, str]) -> None:
        self.mapping = mapping

    def visit_Name(self, node: ast.Name) -> ast.Name:
        if node.id in self.mapping:
            return ast.copy_location(ast.Name(self.mapping[node.id], node.ctx), node)
        return node


def _assigned_names(func: ast.FunctionDef) -> set[str]:
    return {node.id for node in ast.walk(func) if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store)}


def _inlinable(func: ast.FunctionDef) -> bool:
    returns = [n for n in ast.walk(func) if isinstance(n, ast.Return)]
    simple_args = not (func.args.vararg or func.args.kwarg or func.args.kwonlyargs or func.args.defaults)
    return simple_args and len(returns) == 1 and func.body[-1] is returns[0]


class _Inliner:
    """Pastes equation functions into their callers (``x = f(...)`` statements only).

    The callee's locals get unique names, its arguments are bound in order, and its final
    ``return`` becomes the assignment: the same operations in the same order, minus the calls.
    """

    def __init__(self, functions: dict[str, ast.FunctionDef]) -> None:
        self.functions = functions
        self.count = 0
        self.done: dict[str, list[ast.stmt]] = {}

    def body(self, name: str) -> list[ast.stmt]:
        if name not in self.done:
            self.done[name] = self._statements(self.functions[name].body)
        return self.done[name]

    def _statements(self, statements: list[ast.stmt]) -> list[ast.stmt]:
        result: list[ast.stmt] = []
        for stmt in statements:
            for field in ("body", "orelse"):
                if isinstance(stmt, (ast.If, ast.For, ast.While)) and getattr(stmt, field):
                    setattr(stmt, field, self._statements(getattr(stmt, field)))
            result.extend(self._expand(stmt))
        return result

    def _expand(self, stmt: ast.stmt) -> list[ast.stmt]:
        if not (isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.value, ast.Call)):
            return [stmt]
        call = stmt.value
        callee = self.functions.get(call.func.id) if isinstance(call.func, ast.Name) else None
        if callee is None or call.keywords or not _inlinable(callee) or len(call.args) != len(callee.args.args):
            return [stmt]
        self.count += 1
        assigned = _assigned_names(callee)
        # an argument passed under its own name and never re-assigned (p, m) is used as is
        shared = {a.arg for a, value in zip(callee.args.args, call.args, strict=True)
                  if isinstance(value, ast.Name) and value.id == a.arg and a.arg not in assigned}
        local = (assigned | {a.arg for a in callee.args.args}) - shared
        mapping = {n: f"{n}__{callee.name}{self.count}" for n in local}
        pasted = [copy.deepcopy(s) for s in self.body(callee.name)]
        renamer = _Rename(mapping)
        pasted = [renamer.visit(s) for s in pasted]
        binds = [ast.Assign(targets=[ast.Name(mapping[a.arg], ast.Store())], value=value)
                 for a, value in zip(callee.args.args, call.args, strict=True) if a.arg not in shared]
        final = pasted.pop()
        if not isinstance(final, ast.Return) or final.value is None:  # _inlinable: only `return expr` ends
            raise TypeError(f"cannot inline {callee.name}: it does not end in a return")
        return [*binds, *pasted, ast.Assign(targets=stmt.targets, value=final.value)]


def _expression(text: str) -> ast.expr:
    return ast.parse(text, mode="eval").body


def scalar_solver(params: object, modes: object, keep: tuple[int, ...] | None = None) -> types.FunctionType:
    """`solver.solve` compiled for one parameter set and mode, on python floats (cached).

    keep: indices into solve's returned tuple (OUTPUT_COLUMNS + limited); the compiled function
    returns only those, in that order, and computes nothing else. None: all of them.
    """
    return _cached("scalar", params, modes, keep)


def array_solver(params: object, modes: object, keep: tuple[int, ...] | None = None,
                 free: frozenset[str] = frozenset()) -> types.FunctionType:
    """`solver.solve` for numpy arrays with the parameters and mode folded in, returning only
    `keep` (as `scalar_solver`); the same numpy operations as `solve` on each kept output.

    free: parameter names left as run-time reads of the `p` argument instead of constants, so one
    compilation serves every value of them (`MagicFormula.evaluate_with`, the fitter)."""
    return _cached("array", params, modes, keep, free)


def _cached(kind: str, params: object, modes: object, keep: tuple[int, ...] | None,
            free: frozenset[str] = frozenset()) -> types.FunctionType:
    bound = tuple(sorted((k, v) for k, v in vars(params).items() if k not in free))
    key = (kind, keep, free, bound, tuple(getattr(modes, f) for f in _MODE_FLAGS))
    solve = _SOLVER_CACHE.get(key)
    if solve is None:
        if len(_SOLVER_CACHE) >= _SOLVER_CACHE_SIZE:
            _SOLVER_CACHE.pop(next(iter(_SOLVER_CACHE)))
        solve = _SOLVER_CACHE[key] = _compile_solver(kind, params, modes, keep, free)
    return solve


_SOLVER_CACHE: dict[tuple, types.FunctionType] = {}
_SOLVER_CACHE_SIZE = 128


@lru_cache(maxsize=1)
def _inlined_source() -> str:
    """All equation modules as one source text, with `solve`'s callees pasted in (done once)."""
    trees = _module_trees()
    functions = {node.name: node for tree in trees for node in tree.body if isinstance(node, ast.FunctionDef)}
    aliases = _aliases()
    functions.update({alias: functions[target] for alias, target in aliases.items()})
    functions["solve"].body = _Inliner(functions).body("solve")
    prepare(functions["solve"])
    needed = _called_functions(functions)
    body = [node for tree in trees for node in tree.body
            if not isinstance(node, ast.FunctionDef) or node.name in needed]
    module = ast.Module(body=body, type_ignores=[])
    lines = [ast.unparse(ast.fix_missing_locations(module))]
    lines += [f"{alias} = {target}" for alias, target in aliases.items() if alias in needed]
    return "\n".join(lines) + "\n"


def _called_functions(functions: dict[str, ast.FunctionDef]) -> set[str]:
    """`solve` and the functions it still calls after inlining (the rest need not be compiled)."""
    needed, pending = set(), ["solve"]
    while pending:
        name = pending.pop()
        if name in needed:
            continue
        needed.add(name)
        needed.add(functions[name].name)
        pending += [n.id for n in ast.walk(functions[name]) if isinstance(n, ast.Name) and n.id in functions]
    return needed


def specialised_source(kind: str, params: object, modes: object, keep: tuple[int, ...] | None = None,
                       free: frozenset[str] = frozenset()) -> str:
    """The source text `scalar_solver`/`array_solver` compile (for reading and debugging)."""
    return ast.unparse(_specialised_tree(kind, params, modes, keep, free))


def parameters_read(params: object, modes: object, keep: tuple[int, ...], candidates: frozenset[str]) -> frozenset[str]:
    """The `candidates` the outputs `keep` really depend on, for this parameter set and mode: those
    left in the array solver once the other versions' branches and the dead code are gone."""
    tree = _specialised_tree("array", params, modes, keep, candidates)
    return frozenset(node.attr for node in ast.walk(tree) if isinstance(node, ast.Attribute)
                     and isinstance(node.value, ast.Name) and node.value.id == "p" and node.attr in candidates)


def _specialised_tree(kind: str, params: object, modes: object, keep: tuple[int, ...] | None,
                      free: frozenset[str] = frozenset()) -> ast.Module:
    if free and kind == "scalar":
        raise ValueError("free parameters are for the array solver only")
    binder = _Specialise(params, modes) if kind == "scalar" else _Bind(params, modes, free)
    tree = binder.visit(ast.parse(_inlined_source()))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == "solve":
            finish(node, keep)
    return ast.fix_missing_locations(tree)


def _compile_solver(kind: str, params: object, modes: object, keep: tuple[int, ...] | None,
                    free: frozenset[str] = frozenset()) -> types.FunctionType:
    tree = _specialised_tree(kind, params, modes, keep, free)
    code = compile(tree, f"<tyre_node.physics.mf {kind} kernel>", "exec")
    names = _xp.SCALAR if kind == "scalar" else _xp.ARRAY
    namespace: dict[str, object] = {"__builtins__": builtins, **names}
    exec(code, namespace)  # noqa: S102 -- our own package source, not user input
    return namespace["solve"]  # type: ignore[return-value]
