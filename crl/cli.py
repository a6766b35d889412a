"""`key=value` command lines of the small tools built on crl (data collection, conversion, replay, ...)."""

from __future__ import annotations

from collections.abc import Iterable


def key_values(argv: Iterable[str], allowed: Iterable[str], required: Iterable[str] = ()) -> dict[str, str]:
    """The `key=value` arguments as a dict; one ValueError naming every malformed, unknown or missing one."""
    allowed = set(allowed)
    args: dict[str, str] = {}
    bad = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep or key not in allowed:
            bad.append(arg)
        else:
            args[key] = value
    missing = [f"{k}=" for k in required if k not in args]
    if bad or missing:
        problems = ([f"unknown or malformed {bad}"] if bad else []) + ([f"missing {missing}"] if missing else [])
        raise ValueError(f"{'; '.join(problems)}; valid keys: {sorted(allowed)}")
    return args


def flag(args: dict[str, str], key: str, default: bool = False) -> bool:
    """A true/false argument."""
    value = args.get(key, str(default)).lower()
    if value not in ("true", "false"):
        raise ValueError(f"{key}: expected true or false, got {value!r}")
    return value == "true"
