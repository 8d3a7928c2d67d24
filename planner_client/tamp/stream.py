"""Streams: conditional samplers declared in Python (fluent-free, as in PDDLStream).

A stream maps input objects that satisfy its *domain* facts to output objects that satisfy its
*certified* facts. Three kinds:

* ``generator``: ``fn(*input_values)`` returns an iterator; each ``next`` is one call and yields
  either one output tuple, a list of output tuples (a batch, e.g. one diffusion call feeding
  many samples) or ``None``/``[]`` (this call failed; the stream may still succeed later).
  ``StopIteration`` means the stream is exhausted.
* ``function``: ``fn(*input_values)`` returns one output tuple or ``None`` (no solution);
  called at most once.
* ``test``: ``fn(*input_values)`` returns a bool; true certifies the facts. Called at most once.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from planner_client.tamp.pddl import Fact, parse_sexpr

StreamKind = Literal["generator", "function", "test"]


@dataclass(frozen=True)
class StreamInfo:
    """``p_success`` and ``overhead`` order the stream plan (cheap, likely-to-fail first);
    ``eager`` evaluates the stream as soon as its inputs are real (cheap tests such as
    collision checks), so the planner never plans with facts a test already refuted."""

    p_success: float = 0.8
    overhead: float = 1.0
    eager: bool = False


def _fact(x: str | Sequence[str]) -> Fact:
    if isinstance(x, str):
        e = parse_sexpr(x)
        if not isinstance(e, list) or not all(isinstance(a, str) for a in e):
            raise ValueError(f"bad fact {x!r}")
        return tuple(str(a) for a in e)
    return tuple(str(a).lower() for a in x)


@dataclass
class Stream:
    name: str
    inputs: tuple[str, ...]
    domain: tuple[Fact, ...]
    outputs: tuple[str, ...]
    certified: tuple[Fact, ...]
    fn: Callable[..., Any]
    kind: StreamKind = "generator"
    info: StreamInfo = field(default_factory=StreamInfo)
    output_prefix: tuple[str, ...] = ()  # names for real objects, default: the output var

    def __post_init__(self) -> None:
        self.inputs = tuple(v.lower() for v in self.inputs)
        self.outputs = tuple(v.lower() for v in self.outputs)
        self.domain = tuple(_fact(f) for f in self.domain)
        self.certified = tuple(_fact(f) for f in self.certified)
        for v in self.inputs + self.outputs:
            if not v.startswith("?"):
                raise ValueError(f"stream {self.name}: parameter {v!r} must start with '?'")
        dom_vars = {a for f in self.domain for a in f[1:] if a.startswith("?")}
        if set(self.inputs) - dom_vars:
            raise ValueError(
                f"stream {self.name}: inputs {sorted(set(self.inputs) - dom_vars)} "
                "must appear in the domain facts"
            )
        if self.kind == "test" and self.outputs:
            raise ValueError(f"test stream {self.name} cannot have outputs")
        if not self.output_prefix:
            self.output_prefix = tuple(v.lstrip("?") for v in self.outputs)


def stream(
    name: str,
    inputs: Iterable[str],
    domain: Iterable[str | Sequence[str]],
    outputs: Iterable[str],
    certified: Iterable[str | Sequence[str]],
    fn: Callable[..., Any],
    kind: StreamKind = "generator",
    info: StreamInfo | None = None,
) -> Stream:
    """Convenience constructor accepting facts as PDDL strings, e.g. ``"(pose ?b ?p)"``."""
    return Stream(
        name=name,
        inputs=tuple(inputs),
        domain=tuple(_fact(f) for f in domain),
        outputs=tuple(outputs),
        certified=tuple(_fact(f) for f in certified),
        fn=fn,
        kind=kind,
        info=info or StreamInfo(),
    )


class StreamInstance:
    """A stream applied to concrete (real) input objects; remembers its calls and outputs."""

    def __init__(self, stream: Stream, inputs: tuple[str, ...], values: tuple[Any, ...]) -> None:
        self.stream = stream
        self.inputs = inputs
        self.values = values
        self.num_calls = 0
        self.exhausted = False
        self.outputs: list[tuple[Any, ...]] = []  # output *values*, in order
        self.output_names: list[tuple[str, ...]] = []  # filled by the engine
        self.test_result: bool | None = None
        self._iter: Iterator[Any] | None = None

    def call(self) -> list[tuple[Any, ...]]:
        """One call; returns the new output value tuples (empty list: failure)."""
        if self.exhausted:
            return []
        self.num_calls += 1
        s = self.stream
        if s.kind == "test":
            self.exhausted = True
            self.test_result = bool(s.fn(*self.values))
            return [()] if self.test_result else []
        if s.kind == "function":
            self.exhausted = True
            out = s.fn(*self.values)
            new = [] if out is None else [tuple(out)]
        else:
            if self._iter is None:
                self._iter = iter(s.fn(*self.values))
            try:
                out = next(self._iter)
            except StopIteration:
                self.exhausted = True
                return []
            if out is None:
                new = []
            elif isinstance(out, list):
                new = [tuple(o) for o in out]
            else:
                new = [tuple(out)]
        for o in new:
            if len(o) != len(s.outputs):
                raise ValueError(
                    f"stream {s.name} returned {len(o)} values, wants {len(s.outputs)}"
                )
        self.outputs += new
        return new
