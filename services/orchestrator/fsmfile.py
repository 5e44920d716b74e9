"""The FSM description file: a lark grammar and the model it parses into (paper Section 4).

Four sections, as the original team's files had them::

    @Actions
    + go: motion.follow_route          # alias: service.implementation
    @Conditions
    + near: motion.near_target
    @States
    + wait_start_button                # the first state is the initial one
    @FSM
    + wait_start_button
        stop_wheels()                  # entry action
        start_pressed() >> change(next_state: define_origin)   # rule
        near(distance_m: 5) >> stop_wheels() & change(next_state: last_state)

A rule's condition is a call; its consequences are calls joined by ``&``;
``change(next_state: s)`` transitions, and ``last_state`` names the state
before the current one. ``#`` starts a comment. Values are numbers,
strings in double quotes, ``true``/``false`` or bare names.

Parsing only checks the shape; ``checker.py`` checks the meaning.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

from lark import Lark, Token, Transformer, Tree, UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

GRAMMAR = r"""
start: _NL* section*
section: SECTION _NL+ entry*
entry: "+" NAME (":" DOTTED)? _NL+                -> header
     | call _NL+                                  -> entry_action
     | call ">>" call ("&" call)* _NL+            -> rule
call: NAME "(" [arg ("," arg)*] ")"
arg: NAME ":" value
?value: SIGNED_NUMBER -> number
      | ESCAPED_STRING -> string
      | NAME -> word

SECTION: "@" /[A-Za-z]+/
DOTTED: NAME ("." NAME)+
NAME: /[A-Za-z_][A-Za-z0-9_]*/
COMMENT: /#[^\n]*/
_NL: /\r?\n/
%import common.SIGNED_NUMBER
%import common.ESCAPED_STRING
%import common.WS_INLINE
%ignore WS_INLINE
%ignore COMMENT
"""

SECTIONS = ("@Actions", "@Conditions", "@States", "@FSM")
Value = float | int | str | bool


@dataclass(frozen=True)
class Loc:
    """Where something is written: line and column, 1-based."""

    line: int
    column: int


class FsmFileError(ValueError):
    """A description file was refused: ``str()`` is ``file:line:column: sentence`` for each problem."""

    def __init__(self, path: Path | str, problems: list[tuple[Loc | None, str]]) -> None:
        self.path, self.problems = Path(path), problems
        super().__init__("\n".join(self.format(loc, text) for loc, text in problems))

    def format(self, loc: Loc | None, text: str) -> str:
        """One problem as a line."""
        return f"{self.path}:{loc.line}:{loc.column}: {text}" if loc else f"{self.path}: {text}"


@dataclass(frozen=True)
class Call:
    """``name(key: value, ...)``."""

    name: str
    args: dict[str, Value]
    loc: Loc
    arg_locs: dict[str, Loc] = field(default_factory=dict)
    duplicates: tuple[str, ...] = ()

    def __str__(self) -> str:
        args = ", ".join(f"{k}: {v}" for k, v in self.args.items())
        return f"{self.name}({args})"


@dataclass(frozen=True)
class Rule:
    """``condition >> action & action ...``."""

    condition: Call
    actions: tuple[Call, ...]
    loc: Loc

    @property
    def target(self) -> str | None:
        """The ``next_state`` of the rule's ``change``, if it has one."""
        for call in self.actions:
            if call.name == "change":
                value = call.args.get("next_state")
                return str(value) if value is not None else None
        return None


@dataclass(frozen=True)
class Alias:
    """``+ alias: service.implementation``."""

    name: str
    service: str
    implementation: str
    loc: Loc


@dataclass
class Block:
    """One state's part of ``@FSM``."""

    state: str
    loc: Loc
    entry: list[Call] = field(default_factory=list)
    rules: list[Rule] = field(default_factory=list)


@dataclass
class FsmDocument:
    """A parsed description file, before its meaning is checked."""

    path: Path
    actions: list[Alias] = field(default_factory=list)
    conditions: list[Alias] = field(default_factory=list)
    states: list[tuple[str, Loc]] = field(default_factory=list)
    blocks: list[Block] = field(default_factory=list)
    sections: list[tuple[str, Loc]] = field(default_factory=list)
    problems: list[tuple[Loc | None, str]] = field(default_factory=list)


def _loc(token: Token) -> Loc:
    return Loc(token.line or 0, token.column or 0)


class _ToModel(Transformer[Token, object]):
    def number(self, items: list[Token]) -> Value:
        text = str(items[0])
        return float(text) if any(c in text for c in ".eE") else int(text)

    def string(self, items: list[Token]) -> Value:
        return str(items[0])[1:-1].replace('\\"', '"')

    def word(self, items: list[Token]) -> Value:
        text = str(items[0])
        return {"true": True, "false": False}.get(text, text)

    def arg(self, items: list[object]) -> tuple[str, Value, Loc]:
        name = items[0]
        assert isinstance(name, Token)
        return str(name), items[1], _loc(name)  # type: ignore[return-value]

    def call(self, items: list[object]) -> Call:
        name = items[0]
        assert isinstance(name, Token)
        args: dict[str, Value] = {}
        locs: dict[str, Loc] = {}
        duplicates: list[str] = []
        for item in items[1:]:
            if item is None:
                continue
            key, value, loc = cast(tuple[str, Value, Loc], item)
            if key in args:
                duplicates.append(key)
            args[key] = value
            locs[key] = loc
        return Call(str(name), args, _loc(name), locs, tuple(duplicates))


_PARSER = Lark(GRAMMAR, parser="lalr", propagate_positions=True, maybe_placeholders=True)


def _syntax_problem(error: UnexpectedInput, text: str) -> tuple[Loc, str]:
    line, column = error.line or 0, error.column or 0
    if isinstance(error, UnexpectedCharacters):
        # the character at the error's offset (lark counts lines by "\n" only; splitlines() also splits at
        # "\r" and others, so a file with a stray carriage return would point elsewhere)
        position = getattr(error, "pos_in_stream", None)
        char = text[position] if isinstance(position, int) and 0 <= position < len(text) else getattr(error, "char", "")
        return Loc(line, column), f"unexpected character {char!r}"
    if isinstance(error, UnexpectedToken):
        token = error.token
        shown = "end of line" if token.type == "_NL" else f"{str(token)!r}"
        expected = sorted(name for name in error.expected if not name.startswith("_"))
        hint = f"; expected {', '.join(expected[:6])}" if expected else ""
        return Loc(line, column), f"unexpected {shown}{hint}"
    if isinstance(error, UnexpectedEOF):
        return Loc(len(text.splitlines()), 1), "unexpected end of file"
    return Loc(line, column), str(error)


def parse(text: str, path: Path | str = "<fsm>") -> FsmDocument:  # noqa: PLR0912  # one branch per statement kind of the grammar
    """Parse a description file; ``FsmFileError`` on a syntax error (with line and column)."""
    path = Path(path)
    if not text.endswith("\n"):
        text += "\n"
    try:
        tree = _PARSER.parse(text)
    except UnexpectedInput as error:
        raise FsmFileError(path, [_syntax_problem(error, text)]) from None
    document = FsmDocument(path)
    transform = _ToModel()
    for section in tree.children:
        name_token = section.children[0]  # type: ignore[union-attr]
        assert isinstance(name_token, Token)
        name = str(name_token)
        document.sections.append((name, _loc(name_token)))
        if name not in SECTIONS:
            document.problems.append((_loc(name_token), f"unknown section {name}; sections are {', '.join(SECTIONS)}"))
            continue
        block: Block | None = None
        for entry in section.children[1:]:  # type: ignore[union-attr]
            kind = entry.data  # type: ignore[union-attr]
            children = entry.children  # type: ignore[union-attr]
            meta_loc = Loc(entry.meta.line, entry.meta.column)  # type: ignore[union-attr]
            if kind == "header":
                alias_token = cast(Token, children[0])
                target = children[1] if len(children) > 1 else None
                header_name = str(alias_token)
                if name in ("@Actions", "@Conditions"):
                    if target is None:
                        document.problems.append((meta_loc, f"{name} entries read '+ alias: service.name'"))
                        continue
                    service, _, implementation = str(target).partition(".")
                    alias = Alias(header_name, service, implementation, _loc(alias_token))
                    (document.actions if name == "@Actions" else document.conditions).append(alias)
                elif name == "@States":
                    if target is not None:
                        document.problems.append((meta_loc, "@States entries read '+ state_name'"))
                    document.states.append((header_name, _loc(alias_token)))
                else:
                    block = Block(header_name, _loc(alias_token))
                    document.blocks.append(block)
            elif name != "@FSM":
                document.problems.append((meta_loc, f"only '+' entries belong in {name}"))
            elif block is None:
                document.problems.append((meta_loc, "an action or rule before the first '+ state' of @FSM"))
            elif kind == "entry_action":
                block.entry.append(transform.transform(cast(Tree[Token], children[0])))  # type: ignore[arg-type]
            else:
                calls = [transform.transform(cast(Tree[Token], child)) for child in children]
                block.rules.append(Rule(calls[0], tuple(calls[1:]), meta_loc))  # type: ignore[arg-type]
    return document


def read(path: Path | str) -> FsmDocument:
    """Parse a description file from disk."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise FsmFileError(path, [(None, f"cannot read: {error}")]) from error
    return parse(text, path)
