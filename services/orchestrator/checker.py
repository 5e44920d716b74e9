"""Meaning of a description file: names, arguments, states, reachability (paper Section 4).

A file is checked against a ``Library``: the actions and conditions with
their parameter JSON Schemas. Off-line the library is ``schemas.catalog``;
on-line it is built from the registry replies of the running modules, so
``magellan fsm check`` and the orchestrator's start refuse the same files.
Every problem is reported with ``file:line:column`` and a sentence.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from jsonschema import Draft202012Validator

from schemas.catalog import ACTIONS, CONDITIONS, Threshold
from schemas.messages import RegistryReply
from services.orchestrator.builtins import (
    BUILTIN_ACTIONS,
    BUILTIN_CONDITIONS,
    BUILTIN_SERVICE,
    CHANGE,
    LAST_STATE,
    SAFE_STOP,
    Change,
)
from services.orchestrator.fsmfile import Call, FsmDocument, FsmFileError, Loc, Value

Schema = dict[str, Any]


@dataclass
class Library:
    """What modules declare: (service, name) to parameter schema, and condition thresholds."""

    actions: dict[tuple[str, str], Schema] = field(default_factory=dict)
    conditions: dict[tuple[str, str], Schema] = field(default_factory=dict)
    thresholds: dict[tuple[str, str], dict[str, Threshold]] = field(default_factory=dict)

    @classmethod
    def offline(cls) -> Library:
        """The library of ``schemas.catalog`` and the built-ins."""
        library = cls()
        for spec in (a for a in ACTIONS if a.fsm):
            library.actions[(spec.service, spec.name)] = spec.params.model_json_schema()
        for cond in CONDITIONS:
            library.conditions[(cond.service, cond.name)] = cond.params.model_json_schema()
            library.thresholds[(cond.service, cond.name)] = cond.thresholds
        library._add_builtins()
        return library

    @classmethod
    def online(cls, registries: Iterable[RegistryReply]) -> Library:
        """The library the running modules declare (thresholds from the catalog)."""
        library = cls()
        known = {(c.service, c.name): c.thresholds for c in CONDITIONS}
        for reply in registries:
            for entry in reply.actions:
                library.actions[(reply.service, entry.name)] = dict(entry.params_schema)
            for entry in reply.conditions:
                library.conditions[(reply.service, entry.name)] = dict(entry.params_schema)
                library.thresholds[(reply.service, entry.name)] = known.get((reply.service, entry.name), {})
        library._add_builtins()
        return library

    def _add_builtins(self) -> None:
        for name, (model, _) in BUILTIN_ACTIONS.items():
            self.actions[(BUILTIN_SERVICE, name)] = model.model_json_schema()
        for name, (model, _) in BUILTIN_CONDITIONS.items():
            self.conditions[(BUILTIN_SERVICE, name)] = model.model_json_schema()


@dataclass(frozen=True)
class Ref:
    """A resolved call: which service's action or condition, with checked arguments."""

    alias: str
    service: str
    name: str
    args: dict[str, Value]
    loc: Loc

    @property
    def builtin(self) -> bool:
        """Whether the orchestrator runs it itself."""
        return self.service == BUILTIN_SERVICE

    @property
    def key(self) -> tuple[str, str, str]:
        """What identifies the condition's edge: service, name and arguments."""
        return self.service, self.name, repr(sorted(self.args.items()))

    def __str__(self) -> str:
        args = ", ".join(f"{k}: {v}" for k, v in self.args.items())
        return f"{self.alias}({args})"


@dataclass(frozen=True)
class RuleSpec:
    """A checked rule."""

    condition: Ref
    actions: tuple[Ref, ...]
    target: str | None
    loc: Loc


@dataclass(frozen=True)
class StateSpec:
    """A checked state: entry actions and rules."""

    name: str
    entry: tuple[Ref, ...]
    rules: tuple[RuleSpec, ...]
    loc: Loc

    @property
    def final(self) -> bool:
        """A final state has no exits."""
        return not any(rule.target for rule in self.rules)


@dataclass(frozen=True)
class FsmSpec:
    """A description file whose meaning has been checked: ready to interpret or draw."""

    path: str
    initial: str
    states: dict[str, StateSpec]
    services: frozenset[str]
    """Modules the file uses: the orchestrator watches their liveliness."""


class _Checker:
    def __init__(self, document: FsmDocument, library: Library) -> None:
        self.doc, self.library = document, library
        self.problems: list[tuple[Loc | None, str]] = list(document.problems)

    def problem(self, loc: Loc | None, text: str) -> None:
        self.problems.append((loc, text))

    def sections(self) -> None:
        seen: dict[str, Loc] = {}
        for name, loc in self.doc.sections:
            if name in seen:
                self.problem(loc, f"section {name} appears twice (first at line {seen[name].line})")
            seen[name] = loc
        for name in ("@Actions", "@Conditions", "@States", "@FSM"):
            if name not in seen:
                self.problem(None, f"the file has no {name} section")

    def aliases(self) -> tuple[dict[str, tuple[str, str, Loc]], dict[str, tuple[str, str, Loc]]]:
        tables: list[dict[str, tuple[str, str, Loc]]] = []
        for aliases, known, kind in (
            (self.doc.actions, self.library.actions, "action"),
            (self.doc.conditions, self.library.conditions, "condition"),
        ):
            table: dict[str, tuple[str, str, Loc]] = {}
            for alias in aliases:
                if alias.name in table:
                    self.problem(alias.loc, f"{kind} alias {alias.name!r} is declared twice")
                elif (alias.service, alias.implementation) not in known:
                    offered = sorted(n for s, n in known if s == alias.service)
                    hint = (
                        f"; {alias.service} declares {', '.join(offered)}"
                        if offered
                        else (f"; no module {alias.service!r} declares {kind}s")
                    )
                    self.problem(alias.loc, f"unknown {kind} {alias.service}.{alias.implementation}{hint}")
                else:
                    table[alias.name] = (alias.service, alias.implementation, alias.loc)
            tables.append(table)
        return tables[0], tables[1]

    def resolve(self, call: Call, table: dict[str, tuple[str, str, Loc]], kind: str) -> Ref | None:
        builtins = BUILTIN_ACTIONS if kind == "action" else BUILTIN_CONDITIONS
        if call.name in table:
            service, name, _ = table[call.name]
        elif call.name in builtins:
            service, name = BUILTIN_SERVICE, call.name
        else:
            section = "@Actions" if kind == "action" else "@Conditions"
            self.problem(call.loc, f"unknown {kind} {call.name!r}: declare it in {section} or use a built-in")
            return None
        for duplicate in call.duplicates:
            self.problem(call.arg_locs.get(duplicate, call.loc), f"argument {duplicate!r} is given twice")
        schema = (self.library.actions if kind == "action" else self.library.conditions)[(service, name)]
        self.arguments(call, schema, f"{call.name} ({service}.{name})")
        return Ref(call.name, service, name, dict(call.args), call.loc)

    def arguments(self, call: Call, schema: Schema, what: str) -> None:
        for error in Draft202012Validator(schema).iter_errors(call.args):
            key = str(error.path[0]) if error.path else None
            if error.validator == "additionalProperties":
                allowed = sorted(schema.get("properties", {}))
                extra = sorted(set(call.args) - set(allowed))
                for name in extra:
                    hint = f"; it takes {', '.join(allowed)}" if allowed else "; it takes no arguments"
                    self.problem(call.arg_locs.get(name, call.loc), f"{what} has no argument {name!r}{hint}")
                continue
            loc = call.arg_locs.get(key, call.loc) if key else call.loc
            self.problem(loc, f"{what}: {'argument ' + repr(key) + ': ' if key else ''}{error.message}")

    def check(self) -> FsmSpec | None:  # noqa: PLR0912  # one check per rule of the FSM file format, in DESIGN.md's order
        self.sections()
        actions, conditions = self.aliases()
        states: dict[str, Loc] = {}
        for name, loc in self.doc.states:
            if name in states:
                self.problem(loc, f"state {name!r} is declared twice (first at line {states[name].line})")
            elif name in (LAST_STATE, SAFE_STOP):
                self.problem(loc, f"{name!r} is a reserved state name")
            else:
                states[name] = loc
        if not states:
            self.problem(None, "the file declares no state: the first state of @States is the initial one")
        specs: dict[str, StateSpec] = {}
        for block in self.doc.blocks:
            if block.state not in states:
                self.problem(block.loc, f"@FSM describes {block.state!r}, which @States does not declare")
                continue
            if block.state in specs:
                self.problem(block.loc, f"@FSM describes {block.state!r} twice")
                continue
            entry = []
            for call in block.entry:
                if call.name == CHANGE:
                    self.problem(call.loc, "change() belongs in a rule (condition >> change(next_state: s))")
                elif (ref := self.resolve(call, actions, "action")) is not None:
                    entry.append(ref)
            rules = []
            for rule in block.rules:
                condition = self.resolve(rule.condition, conditions, "condition")
                refs: list[Ref] = []
                changes = [call for call in rule.actions if call.name == CHANGE]
                if len(changes) > 1:
                    self.problem(changes[1].loc, "a rule changes state at most once")
                for call in rule.actions:
                    if call.name == CHANGE:
                        self.arguments(call, Change.model_json_schema(), "change")
                        target = call.args.get("next_state")
                        if isinstance(target, str) and target != LAST_STATE and target not in states:
                            self.problem(
                                call.arg_locs.get("next_state", call.loc), f"change to unknown state {target!r}"
                            )
                    elif (ref := self.resolve(call, actions, "action")) is not None:
                        refs.append(ref)
                if condition is not None:
                    rules.append(RuleSpec(condition, tuple(refs), rule.target, rule.loc))
            specs[block.state] = StateSpec(block.state, tuple(entry), tuple(rules), block.loc)
        for name, loc in states.items():
            if name not in specs:
                self.problem(loc, f"state {name!r} has no block in @FSM")
        if states and not self.problems:
            initial = next(iter(states))
            self.reachability(initial, specs)
        if self.problems:
            return None
        services = {
            ref.service
            for state in specs.values()
            for ref in (*state.entry, *(r.condition for r in state.rules), *(a for r in state.rules for a in r.actions))
            if not ref.builtin
        }
        return FsmSpec(str(self.doc.path), next(iter(states)), specs, frozenset(services))

    def reachability(self, initial: str, specs: dict[str, StateSpec]) -> None:
        seen, todo = {initial}, deque([initial])
        while todo:
            for rule in specs[todo.popleft()].rules:
                if rule.target and rule.target != LAST_STATE and rule.target not in seen:
                    seen.add(rule.target)
                    todo.append(rule.target)
        for name, spec in specs.items():
            if name not in seen:
                self.problem(spec.loc, f"state {name!r} cannot be reached from the initial state {initial!r}")


def check(document: FsmDocument, library: Library | None = None) -> FsmSpec:
    """The checked machine; ``FsmFileError`` listing every problem with its location."""
    checker = _Checker(document, library or Library.offline())
    spec = checker.check()
    if spec is None:
        raise FsmFileError(
            document.path, sorted(checker.problems, key=lambda p: (p[0].line, p[0].column) if p[0] else (0, 0))
        )
    return spec
