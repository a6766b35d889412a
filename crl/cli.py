"""One typed `key=value` command line for the tools built on crl (data collection, conversion, replay, export, ...).

Each tool declares its keys once, with a type, a default (or none: required), a range or a set of choices, and a
meaning; `Tool` then gives it `--help` listing them, strict parsing (booleans are `true`/`false`, numbers are
numbers and in range) and the project's error convention: one line naming the key and what was expected, exit
status 2. `crl.train` and `crl.evaluate` take the typed schema's dotted keys instead (crl.config).
"""

from __future__ import annotations

import sys
import textwrap
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REQUIRED = object()
OVERRIDES = "overrides"  # where a Tool with `passthrough` puts the dotted keys it hands on


class UsageError(ValueError):
    """A bad command line: the message names the key and what it expects."""


@dataclass(frozen=True)
class Arg:
    type: type = str  # str, int, float, bool or Path
    default: Any = REQUIRED
    help: str = ""
    min: float | None = None
    choices: tuple[str, ...] | None = None

    def describe(self) -> str:
        if self.choices:
            return "|".join(self.choices)
        kind = {int: "int", float: "float", bool: "true|false", Path: "path"}.get(self.type, "text")
        return f"{kind} >= {self.min:g}" if self.min is not None else kind

    def convert(self, key: str, text: str) -> Any:
        if self.choices:
            if text not in self.choices:
                raise UsageError(f"{key}: expected one of {', '.join(self.choices)}, got {text!r}")
            return text
        if self.type is bool:
            if text.lower() not in ("true", "false"):
                raise UsageError(f"{key}: expected true or false, got {text!r}")
            return text.lower() == "true"
        if self.type in (int, float):
            try:
                value = self.type(text)
            except ValueError:
                raise UsageError(f"{key}: expected {'an integer' if self.type is int else 'a number'}, "
                                 f"got {text!r}") from None
            if self.min is not None and value < self.min:
                raise UsageError(f"{key}: expected {self.describe()}, got {text}")
            return value
        if not text:
            raise UsageError(f"{key}: expected a value after '{key}='")
        return Path(text).expanduser() if self.type is Path else text


@dataclass(frozen=True)
class Tool:
    prog: str  # "python -m <package>.<tool>"
    summary: str
    args: dict[str, Arg]
    # Dotted keys under this prefix (e.g. "task.") are the typed schema's own: they are not parsed here but handed
    # on, in order, as `args[OVERRIDES]`, for crl.config to check against the schema
    passthrough: str | None = None
    passthrough_help: str = ""

    def help(self) -> str:
        required = " ".join(f"{k}=<{a.describe()}>" for k, a in self.args.items() if a.default is REQUIRED)
        lines = [f"usage: {self.prog} {required} [key=value ...]".replace("  ", " "), "",
                 textwrap.fill(self.summary, 100), "", "keys:"]
        width = max(len(f"{k}=<{a.describe()}>") for k, a in self.args.items())
        for key, arg in self.args.items():
            default = "required" if arg.default is REQUIRED else (
                "optional" if arg.default is None else f"default: {_show(arg.default)}")
            lines.append(f"  {f'{key}=<{arg.describe()}>':<{width}}  {arg.help} ({default})")
        if self.passthrough:
            lines.append(f"  {f'{self.passthrough}<key>=<value>':<{width}}  {self.passthrough_help}")
        return "\n".join(lines)

    def parse(self, argv: Iterable[str]) -> dict[str, Any]:
        """The arguments, typed, with defaults filled in; one UsageError naming the first problem."""
        given: dict[str, str] = {}
        handed_on: list[str] = []
        keys = ", ".join([*self.args, *([f"{self.passthrough}<key>"] if self.passthrough else [])])
        for arg in argv:
            key, sep, value = arg.partition("=")
            if not sep:
                raise UsageError(f"{arg!r}: expected key=value; keys: {keys}")
            if self.passthrough and key.startswith(self.passthrough) and len(key) > len(self.passthrough):
                handed_on.append(arg)
                continue
            if key not in self.args:
                raise UsageError(f"{key}: unknown key; keys: {keys}")
            given[key] = value
        missing = [k for k, a in self.args.items() if a.default is REQUIRED and k not in given]
        if missing:
            raise UsageError(f"missing {', '.join(f'{k}=' for k in missing)} ({self.prog} --help lists the keys)")
        parsed = {k: a.convert(k, given[k]) if k in given else a.default for k, a in self.args.items()}
        return {**parsed, OVERRIDES: handed_on} if self.passthrough else parsed

    def main(self, argv: Sequence[str] | None, body: Callable[[dict[str, Any]], int],
             errors: tuple[type[BaseException], ...] = ()) -> int:
        """Run `body(args)`: `--help` prints the keys; a usage error, or one of `errors` (the tool's own
        expected failures, e.g. a missing input file), prints one line and returns 2."""
        argv = sys.argv[1:] if argv is None else list(argv)
        if any(a in ("-h", "--help") for a in argv):
            print(self.help())
            return 0
        try:
            return body(self.parse(argv))
        except (UsageError, *errors) as exc:
            print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2


def _show(value: Any) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)
