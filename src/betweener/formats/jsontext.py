"""JSON from users, read within limits.

Python's ``json`` recurses once per nesting level and accepts ``NaN`` and
``Infinity``, so a crafted request ends in a RecursionError, or in numbers no
motion can hold. :func:`parse_json` first measures the nesting with one
linear scan, then parses, and refuses non-finite constants; every failure is
a one-line ``ValueError`` that names the source.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

MAX_DEPTH = 32  # a request nests 5 levels deep, a project 7

# strings (their brackets do not count) and brackets, in one pass
_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', re.DOTALL)


def json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in ``text`` (0 for a scalar); linear in its length."""
    depth = deepest = 0
    for match in _TOKENS.finditer(text):
        token = match.group()
        if token in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif token in "]}":
            depth -= 1
    return deepest


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number a motion can hold")


def _finite(literal: str) -> float:
    value = float(literal)
    if not math.isfinite(value):
        raise ValueError(f"{literal[:32]} is too large a number")
    return value


def parse_json(text: str | bytes, source: str = "JSON", max_depth: int = MAX_DEPTH) -> Any:
    """Parse ``text``; ValueError '<source>: ...' when it is not JSON, nests deeper than
    ``max_depth`` or holds NaN or Infinity."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ValueError(f"{source}: not UTF-8 text (byte {e.start})") from None
    depth = json_depth(text)
    if depth > max_depth:
        raise ValueError(f"{source}: nested {depth} levels deep, more than the {max_depth} allowed")
    try:
        return json.loads(text, parse_constant=_refuse_constant, parse_float=_finite)
    except json.JSONDecodeError as e:
        raise ValueError(f"{source}: not JSON ({e.msg} at line {e.lineno}, column {e.colno})") from None
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
