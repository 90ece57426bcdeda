"""Formulas written in data files (accommodation laws), evaluated safely.

A formula is a string in the variable ``A`` (accommodation, dioptres) using numbers,
+ - * / **, parentheses and the functions ln, log10, exp, sqrt. It is parsed with
``ast`` and evaluated without ``eval``; anything else is rejected with the formula
quoted.
"""

from __future__ import annotations

import ast
import math
import operator

_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.UAdd: operator.pos, ast.USub: operator.neg}
_FUNCTIONS = {"ln": math.log, "log10": math.log10, "exp": math.exp, "sqrt": math.sqrt}


class FormulaError(ValueError):
    pass


def _check(node, text, variables):
    if isinstance(node, ast.Expression):
        return _check(node.body, text, variables)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return
    if isinstance(node, ast.Name) and node.id in variables:
        return
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        _check(node.left, text, variables)
        _check(node.right, text, variables)
        return
    if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
        _check(node.operand, text, variables)
        return
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS
            and len(node.args) == 1 and not node.keywords):
        _check(node.args[0], text, variables)
        return
    raise FormulaError(f"formula {text!r}: {ast.unparse(node)!r} is not allowed "
                       f"(numbers, {', '.join(sorted(variables))}, + - * / **, {', '.join(_FUNCTIONS)})")


def _evaluate(node, values):
    if isinstance(node, ast.Expression):
        return _evaluate(node.body, values)
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return values[node.id]
    if isinstance(node, ast.BinOp):
        return _BINARY[type(node.op)](_evaluate(node.left, values), _evaluate(node.right, values))
    if isinstance(node, ast.UnaryOp):
        return _UNARY[type(node.op)](_evaluate(node.operand, values))
    return _FUNCTIONS[node.func.id](_evaluate(node.args[0], values))


class Formula:
    def __init__(self, text: str, variables=("A",)):
        self.text = text
        try:
            self._tree = ast.parse(text.replace("^", "**"), mode="eval")
        except SyntaxError as exc:
            raise FormulaError(f"formula {text!r} does not parse: {exc.msg}") from exc
        _check(self._tree, text, set(variables))

    def __call__(self, **values) -> float:
        return float(_evaluate(self._tree, values))

    def __deepcopy__(self, memo):
        """The formula itself: it never changes once parsed, so a copied eye model (every
        EyeModel.configured) shares it instead of copying its syntax tree, ~1 ms of a navarro
        configuration's ~1.3 ms."""
        return self

    def __repr__(self):
        return f"Formula({self.text!r})"
