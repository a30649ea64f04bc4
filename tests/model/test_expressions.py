"""Tests for the safe spec-expression parser."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from impc_framework.errors import LimitError, SpecError
from impc_framework.model.expressions import FUNCTIONS, parse_expression

FIELD = "dynamics.x_dot"
X, Y, THETA, V = (ca.SX.sym(n) for n in ("x", "y", "theta", "v"))
NAMES = {"x": X, "y": Y, "theta": THETA, "v": V, "k": 2.5, "g": 9.81}


def evaluate(text: str | float, points: np.ndarray) -> np.ndarray:
    """Evaluate the parsed expression at each row (x, y, theta, v) of `points`."""
    expr = parse_expression(text, NAMES, field=FIELD)
    assert isinstance(expr, ca.SX)
    f = ca.Function("f", [X, Y, THETA, V], [expr])
    return np.array([float(f(*p)) for p in points])


@pytest.fixture
def points() -> np.ndarray:
    return np.random.default_rng(0).uniform(-3.0, 3.0, size=(20, 4))


@pytest.mark.parametrize(
    ("text", "reference"),
    [
        ("v*cos(theta)", lambda x, y, th, v: v * np.cos(th)),
        ("x^2 + y^2 - 4", lambda x, y, th, v: x**2 + y**2 - 4),
        ("-x^2", lambda x, y, th, v: -(x**2)),
        ("2^3^2", lambda x, y, th, v: 512.0 + 0 * x),
        ("atan2(y, x)", lambda x, y, th, v: np.arctan2(y, x)),
        ("sqrt(abs(x))*exp(-y)/3", lambda x, y, th, v: np.sqrt(np.abs(x)) * np.exp(-y) / 3),
        ("tanh(x) - log(1 + x^2)", lambda x, y, th, v: np.tanh(x) - np.log(1 + x**2)),
        ("1e-3*x", lambda x, y, th, v: 1e-3 * x),
        ("k*v - g*sin(theta)", lambda x, y, th, v: 2.5 * v - 9.81 * np.sin(th)),
        ("tan(theta/4) + x**2", lambda x, y, th, v: np.tan(th / 4) + x**2),
        ("  +x - -y ", lambda x, y, th, v: x + y),
        ("(x +\n y)", lambda x, y, th, v: x + y),
    ],
)
def test_numerical_agreement(text, reference, points):
    np.testing.assert_allclose(evaluate(text, points), reference(*points.T), rtol=1e-12)


@pytest.mark.parametrize(
    ("text", "reference"),
    [
        ("x^2 + 1", lambda x, y, th, v: x**2 + 1),
        ("-x^2", lambda x, y, th, v: -(x**2)),
        ("x^2*y", lambda x, y, th, v: (x**2) * y),
        ("2*x^2", lambda x, y, th, v: 2 * x**2),
        ("x^-1", lambda x, y, th, v: 1 / x),
    ],
)
def test_caret_has_power_precedence(text, reference, points):
    np.testing.assert_allclose(evaluate(text, points), reference(*points.T), rtol=1e-12)


def test_numbers_and_float_constants():
    assert float(parse_expression(3, NAMES, field=FIELD)) == 3.0
    assert float(parse_expression(-1.5, NAMES, field=FIELD)) == -1.5
    k = parse_expression("k", NAMES, field=FIELD)
    assert isinstance(k, ca.SX) and float(k) == 2.5


def test_functions_whitelist():
    expected = {"sin", "cos", "tan", "exp", "log", "sqrt", "atan2", "tanh", "abs"}
    assert set(FUNCTIONS) == expected


def rejects(text: object, *pieces: str, error: type[Exception] = SpecError) -> SpecError:
    with pytest.raises(error) as info:
        parse_expression(text, NAMES, field=FIELD)
    err = info.value
    assert err.field == FIELD
    assert err.value is text
    for piece in pieces:
        assert piece in str(err)
    return err


def test_unknown_name_lists_allowed_names_and_functions():
    err = rejects("x + z", "'z'", "x, y, theta, v", "sin, cos")
    assert "unknown name" in str(err)


def test_rejects_import_call():
    rejects("__import__('os')", "__import__")


def test_rejects_attribute_access():
    rejects("x.__class__", "__class__", "Attribute")


def test_rejects_non_whitelisted_call():
    rejects("open('f')", "unknown function 'open'")


def test_rejects_call_of_non_name():
    rejects("(lambda: 1)()", "only calls")


def test_rejects_list():
    rejects("[x]", "List", "[x]")


def test_rejects_subscript():
    rejects("x[0]", "Subscript", "x[0]")


def test_rejects_string():
    rejects("'a'", "only numbers", "'a'")


def test_rejects_conditional():
    rejects("x if y else 1", "IfExp", "x if y else 1")


def test_rejects_comparison():
    rejects("x < 1", "Compare", "x < 1")


def test_rejects_boolean_op():
    rejects("x and y", "BoolOp", "x and y")


def test_rejects_lambda():
    rejects("lambda: 1", "Lambda")


def test_rejects_wrong_arity():
    rejects("sin(x, y)", "'sin' takes 1", "sin(x, y)")
    rejects("atan2(x)", "'atan2' takes 2", "atan2(x)")


def test_rejects_keyword_arguments():
    rejects("sin(x=1)", "keyword", "sin(x=1)")


def test_rejects_empty():
    rejects("", "empty")
    rejects("   ", "empty")


def test_rejects_syntax_error():
    rejects("x +", "cannot parse expression")
    rejects("(x", "cannot parse expression")


def test_rejects_bool_literal_and_bool_value():
    rejects("True", "only numbers", "True")
    rejects(True, "expected an expression string")


def test_rejects_complex_and_non_finite():
    rejects("1j", "only numbers", "1j")
    rejects("1e999", "not finite")
    rejects(float("nan"), "finite")


def test_rejects_function_used_as_value():
    rejects("sin + 1", "function 'sin' used as a value")


def test_rejects_other_operators():
    rejects("x % 2", "Mod")
    rejects("x // 2", "FloorDiv")
    rejects("not x", "Not")
    rejects("x & y", "BitAnd")


def test_rejects_long_input():
    rejects("x+" * 5000 + "x", "too long", error=LimitError)


@pytest.mark.parametrize(
    "text",
    [
        "(" * 500 + "x" + ")" * 500,
        "-" * 9000 + "x",
        "+".join(["x"] * 4000),
        "sin(" * 1000 + "x" + ")" * 1000,
    ],
)
def test_deep_nesting_is_a_spec_error(text):
    # Either a correct parse or a SpecError is fine; RecursionError/MemoryError is not.
    try:
        expr = parse_expression(text, NAMES, field=FIELD)
    except SpecError as err:
        assert err.field == FIELD
        assert "nest" in str(err) or "cannot parse" in str(err)
    else:
        assert isinstance(expr, ca.SX)


def test_moderate_nesting_parses():
    expr = parse_expression("(" * 50 + "x" + ")" * 50, NAMES, field=FIELD)
    assert ca.is_equal(expr, X)
