"""Safe parsing of arithmetic expressions from spec files into CasADi SX.

Spec files (YAML/TOML) describe dynamics, costs and constraints as strings such as
``"v*cos(theta)"`` or ``"x^2 + y^2 - 4"``. They are untrusted data, so nothing here ever
evaluates Python code: :func:`ast.parse` only builds a syntax tree, which is then walked with
an explicit whitelist of node types and translated operation by operation into CasADi.
"""

from __future__ import annotations

import ast
import io
import math
import numbers
import operator
import tokenize
from collections.abc import Callable, Mapping
from types import MappingProxyType

import casadi as ca

from impc_framework import limits, validate
from impc_framework.errors import SpecError

__all__ = ["FUNCTIONS", "parse_expression", "rename_names"]

FUNCTIONS: Mapping[str, Callable] = MappingProxyType(
    {
        "sin": ca.sin,
        "cos": ca.cos,
        "tan": ca.tan,
        "exp": ca.exp,
        "log": ca.log,
        "sqrt": ca.sqrt,
        "atan2": ca.atan2,
        "tanh": ca.tanh,
        "abs": ca.fabs,
    }
)
_ARITY: Mapping[str, int] = MappingProxyType({"atan2": 2})  # every other function takes 1

# Bounds the recursive walk well below Python's recursion limit, so hostile nesting ends in a
# SpecError instead of a RecursionError; no hand-written model needs anywhere near this much.
_MAX_DEPTH = 200

_BINOPS: Mapping[type, Callable] = MappingProxyType(
    {
        ast.Add: operator.add,
        ast.Sub: operator.sub,
        ast.Mult: operator.mul,
        ast.Div: operator.truediv,
        ast.Pow: operator.pow,
    }
)
_UNARYOPS: Mapping[type, Callable] = MappingProxyType(
    {ast.USub: operator.neg, ast.UAdd: operator.pos}
)


def _substitute_tokens(text: str, replacement: Callable[[tokenize.TokenInfo], str | None]) -> str:
    """``text`` with every token for which ``replacement`` gives a string replaced by it; the
    rest of the text, spacing included, is kept as written."""
    lines = io.StringIO(text).readlines()
    starts = [0]
    for line in lines:
        starts.append(starts[-1] + len(line))
    hits = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        new = replacement(tok)
        if new is not None:
            hits.append((starts[tok.start[0] - 1] + tok.start[1], len(tok.string), new))
    for offset, size, new in reversed(hits):
        text = text[:offset] + new + text[offset + size :]
    return text


def _caret_to_pow(text: str) -> str:
    """Rewrite every ``^`` operator token as ``**``.

    A plain ``str.replace`` would be wrong, and parsing ``^`` as :class:`ast.BitXor` would give it
    the lowest arithmetic precedence (``x^2 + 1`` would mean ``x^(2+1)``). Rewriting the token gives
    it the precedence and right associativity of ``**``, which is what users mean.
    """
    return _substitute_tokens(
        text, lambda tok: "**" if tok.type == tokenize.OP and tok.string == "^" else None
    )


def rename_names(text: str | int | float, mapping: Mapping[str, str]) -> str | int | float:
    """An expression with every name in ``mapping`` replaced (numbers pass through unchanged).

    Token by token, so a name inside a longer one (``x`` in ``xv``) is never touched; call it
    on text :func:`parse_expression` accepted (it does not check the grammar itself).

    Parameters
    ----------
    text : str or int or float
        The expression, or a number.
    mapping : Mapping[str, str]
        Old name to new name; names not in it are kept.

    Returns
    -------
    str or int or float
        The renamed expression, spacing kept as written; a number unchanged.
    """
    if not isinstance(text, str):
        return text
    return _substitute_tokens(
        text, lambda tok: mapping.get(tok.string) if tok.type == tokenize.NAME else None
    )


def parse_expression(
    text: str | int | float, names: Mapping[str, ca.SX | float], *, field: str
) -> ca.SX:
    """Parse an arithmetic expression into a CasADi SX.

    Parameters
    ----------
    text : str or int or float
        The expression. It may use numeric literals, the keys of `names`, the operators
        ``+ - * /``, ``^`` or ``**`` (power), unary ``-``/``+``, parentheses and the functions in
        :data:`FUNCTIONS`. A number is returned as a constant.
    names : Mapping[str, casadi.SX or float]
        Declared state, input and constant names and the values they stand for.
    field : str
        The spec field `text` came from, used in error messages.

    Returns
    -------
    casadi.SX
        The expression built from the symbols and constants in `names`.

    Raises
    ------
    SpecError
        If `text` is not a finite number or a string of the grammar above, changes under
        Unicode NFKC, nests more than 200 operations deep, or has a constant part that
        evaluates to NaN or ±inf (``10^400``, ``1/0``); the message names the offending piece.
    LimitError
        If `text` is longer than :data:`~impc_framework.limits.EXPRESSION_CHARS`.
    """

    def fail(message: str) -> SpecError:
        return SpecError(field, text, message)

    if isinstance(text, numbers.Real) and not isinstance(text, bool):
        if not math.isfinite(text):
            raise fail("number must be finite")
        return ca.SX(float(text))
    if not isinstance(text, str):
        raise fail(f"expected an expression string or a number, not {type(text).__name__}")
    limits.EXPRESSION_CHARS.check(len(text), field, text)
    validate.nfkc_normal(text, field)
    source = text.strip()  # ast.parse rejects leading whitespace as an indent
    if not source:
        raise fail("expression is empty")
    try:
        source = _caret_to_pow(source)
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        raise fail(f"cannot parse expression: {exc.msg}") from None
    except (ValueError, tokenize.TokenError) as exc:
        raise fail(f"cannot parse expression: {exc.args[0] if exc.args else exc}") from None
    except (RecursionError, MemoryError):
        raise fail("cannot parse expression: nested too deeply") from None

    functions = ", ".join(FUNCTIONS)

    def show(node: ast.AST) -> str:
        # Only called on error paths: extracting source for every node would be quadratic.
        piece = ast.get_source_segment(source, node) or ast.unparse(node)
        return repr(piece if len(piece) <= 80 else piece[:77] + "...")

    def finite(node: ast.AST, result: ca.SX) -> ca.SX:
        # A literal 1e400 is refused above; the same overflow written as 10**400 (or 1/0, or
        # log(0)) is refused here, where its value first appears.
        result = ca.SX(result)
        if result.is_constant():
            value = float(ca.evalf(result))
            if not math.isfinite(value):
                raise fail(f"{show(node)} evaluates to {value}, not a finite number")
        return result

    def build(node: ast.AST, depth: int) -> ca.SX:
        if depth > _MAX_DEPTH:
            raise fail(
                f"expression nested too deeply (more than {_MAX_DEPTH} levels of operations)"
            )
        if isinstance(node, ast.Constant):
            value = node.value
            # bool is an int subclass, and YAML `true` must not silently become 1.
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise fail(f"only numbers are allowed as literals, not {show(node)}")
            try:
                number = float(value)
            except OverflowError:
                number = math.inf
            if not math.isfinite(number):
                raise fail(f"number {show(node)} is not finite")
            # Constants become SX at once so that e.g. 1/0 and (-8)^(1/3) follow CasADi
            # semantics (inf, nan, then refused) instead of raising or turning complex in Python.
            return ca.SX(number)
        if isinstance(node, ast.Name):
            if node.id in FUNCTIONS:
                raise fail(f"function '{node.id}' used as a value; call it, e.g. {node.id}(x)")
            if node.id not in names:
                allowed = ", ".join(names) or "(none)"
                raise fail(
                    f"unknown name '{node.id}'; allowed names: {allowed}; functions: {functions}"
                )
            value = names[node.id]
            return value if isinstance(value, ca.SX) else ca.SX(float(value))
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            left = build(node.left, depth + 1)
            return finite(node, _BINOPS[type(node.op)](left, build(node.right, depth + 1)))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARYOPS:
            return finite(node, _UNARYOPS[type(node.op)](build(node.operand, depth + 1)))
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise fail(f"only calls of the functions {functions} are allowed, not {show(node)}")
            name = node.func.id
            if name not in FUNCTIONS:
                raise fail(f"unknown function '{name}' in {show(node)}; functions: {functions}")
            if node.keywords:
                raise fail(f"keyword arguments are not allowed: {show(node)}")
            arity = _ARITY.get(name, 1)
            if len(node.args) != arity:
                raise fail(
                    f"'{name}' takes {arity} argument(s), got {len(node.args)}: {show(node)}"
                )
            args = []  # a loop, not a comprehension: one stack frame per nesting level
            for arg in node.args:
                args.append(build(arg, depth + 1))
            return finite(node, FUNCTIONS[name](*args))
        if isinstance(node, ast.BinOp | ast.UnaryOp):
            raise fail(f"operator {type(node.op).__name__} is not allowed: {show(node)}")
        raise fail(f"{type(node).__name__} syntax is not allowed: {show(node)}")

    return ca.SX(build(tree.body, 0))
