"""The domains' static descriptions and spec strings built from keyword arguments.

Every orla environment is named by a spec string (``column-balls:balls=4,columns=random``); this
module turns Gymnasium-style keyword arguments into one, so ``balls=4, columns="random"`` and the
string name the same instance. The Rust side checks every key and value and names the problem.
"""

from __future__ import annotations

from typing import Any

from orla import _orla

_DOMAINS = {d["name"]: d for d in _orla.domains()}

# One Gymnasium id per domain: `column-balls` is `orla/ColumnBalls-v0`.
GYM_IDS = {name: "orla/" + "".join(p.capitalize() for p in name.split("-")) + "-v0" for name in _DOMAINS}


def domains() -> list[str]:
    """The domain names, in the paper's order."""
    return list(_DOMAINS)


def domain_info(name: str) -> dict[str, Any]:
    """A domain's description: summary, actions, object types, parameters, train and test suites."""
    try:
        return dict(_DOMAINS[name])
    except KeyError:
        raise ValueError(f"unknown domain `{name}` (known: {', '.join(_DOMAINS)})") from None


def train_suite(name: str) -> list[str]:
    """The spec strings a policy of this domain trains on."""
    return list(domain_info(name)["train"])


def test_suite(name: str) -> list[str]:
    """The spec strings of this domain's zero-shot test."""
    return list(domain_info(name)["test"])


def _value(key: str, value: Any) -> str:
    # Navigation's fixed goal is `X:Y`; a pair reads naturally from Python.
    if isinstance(value, (tuple, list)):
        return ":".join(_value(key, v) for v in value)
    if isinstance(value, bool):
        raise TypeError(f"`{key}={value!r}`: no orla parameter is a boolean")
    return str(value)


def spec_string(base: str, **params: Any) -> str:
    """The canonical spec of domain (or spec) ``base`` with ``params`` added.

    >>> spec_string("column-balls", columns="random", balls=4)
    'column-balls:balls=4,columns=random'
    """
    text = base
    if params:
        extra = ",".join(f"{k}={_value(k, v)}" for k, v in params.items())
        text = f"{base},{extra}" if ":" in base else f"{base}:{extra}"
    return _orla.canonical_spec(text)
