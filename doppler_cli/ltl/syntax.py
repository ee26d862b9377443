"""LTL formulas: a hash-consed AST, smart constructors that simplify, a parser and a printer.

Formulas are immutable and *interned*: building a formula that is structurally equal to one
that already exists returns the existing object.  So ``f is g`` is formula equality, and
``==`` and ``hash`` are identity based (O(1)).  Interned formulas live for the life of the
process; that is fine here because the formulas a run touches are the task set and its
progression closure.

Smart constructors (:func:`Not`, :func:`And`, :func:`Or`, :func:`Next`, :func:`Until`,
:func:`Eventually`, :func:`Always`, :func:`Implies`) simplify while building, so equal-by-
simplification formulas become the same object (progression additionally keeps its results
in conjunctive normal form, see :mod:`.normalform`, which makes closures finite):

* ``~true = false``, ``~false = true``, ``~~a = a``;
* ``&`` and ``|`` are n-ary: nested operands are flattened, ``true``/``false`` absorbed
  (``a & true = a``, ``a & false = false``, and dually for ``|``), duplicates removed
  (idempotence), ``a & ~a = false`` and ``a | ~a = true``, and the operands sorted by a
  deterministic key (propositions first, then negated propositions, then the rest, each
  group by canonical text);
* ``a -> b`` is sugar for ``~a | b`` (there is no implication node);
* ``X false = false`` (``X`` is LTLf's strong next, so ``X true`` -- "a next step exists" --
  is kept: it is false at the last step);
* ``a U true = true``, ``a U false = false``, ``false U a = a``, ``true U a = F a``
  (``F a`` *is* ``true U a`` in the paper);
* ``F false = false``, ``F F a = F a`` (``F true`` -- "a step exists" -- is kept; see
  :mod:`.progression`);
* ``G true = true``, ``G false = false``, ``G G a = G a``.

Concrete syntax (compatible with LTLDoG / LTL2Action task files)::

    formula := until
    until   := implies [ 'U' until ]          right-associative, lowest precedence
    implies := or [ '->' implies ]            right-associative
    or      := and { '|' and }
    and     := unary { '&' unary }
    unary   := ( '~' | '!' | 'X' | 'F' | 'G' ) unary | atom
    atom    := PROP | 'true' | 'false' | '(' formula ')'
    PROP    := [a-z_][a-z0-9_]*               ('true' and 'false' are reserved)

so precedence is unary > ``&`` > ``|`` > ``->`` > ``U``: ``(G (~p0) & (~p1))`` is
``(G ~p0) & ~p1`` and ``a U b U c`` is ``a U (b U c)``.  ``True``/``False`` are accepted as
aliases of the constants, and a run of ``X``/``F``/``G`` may be written together (``GF p``).

``str(f)`` is the one canonical text of ``f``: binary operators are printed with spaces, ``~``
is glued to its operand, ``X``/``F``/``G`` are followed by a space, and every binary
sub-formula that is an operand of another operator is parenthesized
(``~p0 U (p1 & (~p2 U p3))``), so ``parse(str(f)) is f`` for every formula.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Iterable

__all__ = [
    "AND",
    "ALWAYS",
    "EVENTUALLY",
    "FALSE",
    "FALSE_OP",
    "Formula",
    "LTLSyntaxError",
    "NEXT",
    "NOT",
    "OR",
    "PROP",
    "TRUE",
    "TRUE_OP",
    "UNTIL",
    "Always",
    "And",
    "Eventually",
    "Implies",
    "Next",
    "Not",
    "Or",
    "Prop",
    "Until",
    "ast_height",
    "formula_depth",
    "parse",
    "propositions_of",
    "subformulas",
]

# Operator names double as the graph vocabulary (see graph.py).
PROP = "prop"
TRUE_OP = "true"
FALSE_OP = "false"
NOT = "not"
AND = "and"
OR = "or"
NEXT = "next"
UNTIL = "until"
EVENTUALLY = "eventually"
ALWAYS = "always"

_BINARY = frozenset((AND, OR, UNTIL))
_UNARY_SYMBOL = {NOT: "~", NEXT: "X ", EVENTUALLY: "F ", ALWAYS: "G "}
_INFIX_SYMBOL = {AND: " & ", OR: " | ", UNTIL: " U "}

PROP_RE = re.compile(r"[a-z_][a-z0-9_]*\Z")
_RESERVED = frozenset(("true", "false"))


class Formula:
    """One interned LTL formula node.  Build formulas with the constructors, never directly.

    Attributes: ``op`` (one of the operator names above), ``args`` (tuple of child formulas;
    n-ary for ``and``/``or``, two for ``until``, one for unary operators, none for leaves) and
    ``name`` (the proposition name, ``None`` for other nodes).
    """

    __slots__ = ("op", "args", "name", "_str", "_key", "_memo", "__weakref__")

    op: str
    args: tuple[Formula, ...]
    name: str | None

    def __init__(self, *_a: object, **_k: object) -> None:  # pragma: no cover - guard
        raise TypeError("build formulas with parse() or the constructors (Prop, And, ...)")

    def __str__(self) -> str:
        return self._str

    def __repr__(self) -> str:
        return f"Formula({self._str!r})"

    # Interned objects must stay unique through copy and pickle (multiprocessing workers).
    def __copy__(self) -> Formula:
        return self

    def __deepcopy__(self, memo: dict) -> Formula:
        return self

    def __reduce__(self) -> tuple:
        return (parse, (self._str,))

    def __setattr__(self, key: str, value: object) -> None:
        # Only the progression memo may be attached after construction.
        if key != "_memo":
            raise AttributeError("formulas are immutable")
        object.__setattr__(self, key, value)

    @property
    def is_const(self) -> bool:
        """True for the constants ``true`` and ``false``."""
        return self.op is TRUE_OP or self.op is FALSE_OP


_INTERN: dict[tuple, Formula] = {}


def _render_operand(child: Formula) -> str:
    return f"({child._str})" if child.op in _BINARY else child._str


def _make(op: str, args: tuple[Formula, ...], name: str | None = None) -> Formula:
    """Return the unique node ``(op, args, name)``, creating it (and its text) if new."""
    key = (op, args, name)
    node = _INTERN.get(key)
    if node is not None:
        return node
    if op is PROP:
        text = name
    elif op is TRUE_OP or op is FALSE_OP:
        text = op
    elif op in _BINARY:
        text = _INFIX_SYMBOL[op].join(_render_operand(a) for a in args)
    else:
        text = _UNARY_SYMBOL[op] + _render_operand(args[0])
    node = object.__new__(Formula)
    setattr_ = object.__setattr__
    setattr_(node, "op", op)
    setattr_(node, "args", args)
    setattr_(node, "name", name)
    setattr_(node, "_str", text)
    # Sort key for & / | operands: atoms, then negated atoms, then the rest; the canonical
    # text is unique per formula, so the order is total and deterministic across runs.
    if op is PROP:
        rank = 0
    elif op is NOT and args[0].op is PROP:
        rank = 1
    else:
        rank = 2
    setattr_(node, "_key", (rank, text))
    setattr_(node, "_memo", None)
    _INTERN[key] = node
    return node


TRUE: Formula = _make(TRUE_OP, ())
FALSE: Formula = _make(FALSE_OP, ())


def Prop(name: str) -> Formula:
    """The atomic proposition ``name`` (``[a-z_][a-z0-9_]*``, not ``true``/``false``)."""
    node = _INTERN.get((PROP, (), name))
    if node is not None:
        return node
    if not isinstance(name, str) or not PROP_RE.match(name) or name in _RESERVED:
        raise ValueError(f"invalid proposition name {name!r} (expected [a-z_][a-z0-9_]*)")
    return _make(PROP, (), name)


def Not(a: Formula) -> Formula:
    """``~a`` with ``~true = false``, ``~false = true``, ``~~a = a``."""
    if a is TRUE:
        return FALSE
    if a is FALSE:
        return TRUE
    if a.op is NOT:
        return a.args[0]
    return _make(NOT, (a,))


def _nary(op: str, unit: Formula, zero: Formula, operands: Iterable[Formula]) -> Formula:
    # Flatten, absorb constants, deduplicate (a dict keeps it deterministic), detect x & ~x.
    seen: dict[Formula, None] = {}
    for a in operands:
        if a is zero:
            return zero
        if a is unit:
            continue
        if a.op is op:
            for b in a.args:
                seen[b] = None
        else:
            seen[a] = None
    if not seen:
        return unit
    if len(seen) == 1:
        return next(iter(seen))
    for a in seen:
        if a.op is NOT and a.args[0] in seen:
            return zero
    return _make(op, tuple(sorted(seen, key=_sort_key)))


def _sort_key(f: Formula) -> tuple[int, str]:
    return f._key


def And(*operands: Formula) -> Formula:
    """n-ary conjunction (flattened, simplified, operands sorted); ``And()`` is ``true``."""
    return _nary(AND, TRUE, FALSE, operands)


def Or(*operands: Formula) -> Formula:
    """n-ary disjunction (flattened, simplified, operands sorted); ``Or()`` is ``false``."""
    return _nary(OR, FALSE, TRUE, operands)


def Implies(a: Formula, b: Formula) -> Formula:
    """``a -> b``, which is sugar for ``~a | b``."""
    return Or(Not(a), b)


def Next(a: Formula) -> Formula:
    """``X a`` (strong next) with ``X false = false``; ``X true`` stays: it says "this is not
    the last step", false at the end of a finite trace."""
    if a is FALSE:
        return a
    return _make(NEXT, (a,))


def Until(a: Formula, b: Formula) -> Formula:
    """``a U b`` with ``a U true = true``, ``a U false = false``, ``false U b = b`` and
    ``true U b = F b``."""
    if b.is_const:
        return b
    if a is FALSE:
        return b
    if a is TRUE:
        return Eventually(b)
    return _make(UNTIL, (a, b))


def Eventually(a: Formula) -> Formula:
    """``F a`` (= ``true U a``) with ``F false = false`` and ``F F a = F a``.  ``F true`` stays:
    it holds wherever there is a step at all, and progression uses it to mark what an ``X``
    leaves for the next step (false if the trace ends first, see :mod:`.progression`)."""
    if a is FALSE or a.op is EVENTUALLY:
        return a
    return _make(EVENTUALLY, (a,))


def Always(a: Formula) -> Formula:
    """``G a`` with ``G true = true``, ``G false = false``, ``G G a = G a``."""
    if a.is_const or a.op is ALWAYS:
        return a
    return _make(ALWAYS, (a,))


# ----------------------------------------------------------------------------- inspection


def subformulas(f: Formula) -> list[Formula]:
    """All distinct sub-formulas of ``f`` (``f`` included, last), children before parents
    (a post-order of the formula DAG, left to right), so bottom-up passes can read it in
    order."""
    out: dict[Formula, None] = {}
    stack: list[tuple[Formula, bool]] = [(f, False)]
    while stack:
        g, expanded = stack.pop()
        if g in out:
            continue
        if expanded or not g.args:
            out[g] = None
            continue
        stack.append((g, True))
        stack.extend((c, False) for c in reversed(g.args) if c not in out)
    return list(out)


def propositions_of(f: Formula) -> frozenset[str]:
    """The proposition names occurring in ``f``."""
    return frozenset(g.name for g in subformulas(f) if g.op is PROP)


def ast_height(f: Formula) -> int:
    """Number of nodes on the longest root-to-leaf path (a proposition has height 1)."""
    heights: dict[Formula, int] = {}
    for g in subformulas(f):
        heights[g] = 1 + max((heights[c] for c in g.args), default=0)
    return heights[f]


_TEMPORAL = frozenset((UNTIL, EVENTUALLY, ALWAYS, NEXT))


def formula_depth(f: Formula) -> int:
    """Temporal nesting depth: the most temporal operators (U, F, G, X) on one root-to-leaf
    path.  For the ``until`` template this is the number of Until levels (``~a U b`` is 1,
    ``~a U (b & (~c U d))`` is 2); for ``eventually`` it is the sequence length."""
    depth: dict[Formula, int] = {}
    for g in subformulas(f):
        inner = max((depth[c] for c in g.args), default=0)
        depth[g] = inner + (g.op in _TEMPORAL)
    return depth[f]


# ----------------------------------------------------------------------------- errors


class LTLSyntaxError(ValueError):
    """A formula (or task file) that does not parse.

    ``message`` is the bare message (``expected ')'``); ``col`` is 1-based (``None`` when the
    error is about a whole file); ``line`` and ``path`` are set when the text came from a file.
    ``str(err)`` is ``path:line:col: message`` with the unknown parts left out, so a CLI can
    print it as it is.  ``exit_code`` is 2 (bad input) for CLIs that map errors to codes.
    """

    exit_code = 2

    def __init__(
        self,
        message: str,
        col: int | None = None,
        *,
        line: int | None = None,
        path: str | None = None,
        text: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.col = col
        self.line = line
        self.path = path
        self.text = text

    def __str__(self) -> str:
        if self.path is None and self.line is None and self.col is not None:
            return f"col {self.col}: {self.message}"
        where = [str(p) for p in (self.path, self.line, self.col) if p is not None]
        return ":".join(where) + ": " + self.message if where else self.message

    def __reduce__(self) -> tuple:
        return (_rebuild_error, (self.message, self.col, self.line, self.path, self.text))


def _rebuild_error(message, col, line, path, text):  # pickling support
    return LTLSyntaxError(message, col, line=line, path=path, text=text)


# ----------------------------------------------------------------------------- parser

_TOKEN_RE = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<word>[a-z_][a-z0-9_]*)
  | (?P<upper>[A-Z][A-Za-z0-9_]*)
  | (?P<arrow>->)
  | (?P<sym>[~!&|()])
    """,
    re.VERBOSE,
)
_UPPER_OPS = {"U": "U", "X": "X", "F": "F", "G": "G"}
_UPPER_CONSTS = {"True": "true", "False": "false"}
_UNARY_TOKENS = {"~": Not, "!": Not, "X": Next, "F": Eventually, "G": Always}
_EOF = "<eof>"


def _tokenize(text: str) -> list[tuple[str, int]]:
    """Split ``text`` into (token, 1-based column) pairs, ending with an EOF marker."""
    tokens: list[tuple[str, int]] = []
    pos, n = 0, len(text)
    while pos < n:
        m = _TOKEN_RE.match(text, pos)
        if m is None:
            ch = text[pos]
            hint = " (did you mean '->'?)" if ch in "-=>" else ""
            raise LTLSyntaxError(f"unknown operator {ch!r}{hint}", pos + 1)
        kind = m.lastgroup
        tok = m.group()
        if kind == "upper":
            if tok in _UPPER_OPS:
                tokens.append((tok, pos + 1))
            elif tok in _UPPER_CONSTS:
                tokens.append((_UPPER_CONSTS[tok], pos + 1))
            elif set(tok) <= {"X", "F", "G"}:
                # "GF p" / "FG p": a run of unary temporal operators written together.
                tokens.extend((c, pos + 1 + i) for i, c in enumerate(tok))
            else:
                raise LTLSyntaxError(f"unknown operator {tok!r}", pos + 1)
        elif kind != "ws":
            tokens.append((tok, pos + 1))
        pos = m.end()
    tokens.append((_EOF, len(text.rstrip()) + 1))
    return tokens


class _Parser:
    def __init__(self, text: str, props: frozenset[str] | None) -> None:
        self.tokens = _tokenize(text)
        self.i = 0
        self.props = props

    def peek(self) -> str:
        return self.tokens[self.i][0]

    def col(self) -> int:
        return self.tokens[self.i][1]

    def fail(self, message: str) -> LTLSyntaxError:
        return LTLSyntaxError(message, self.col())

    def formula(self) -> Formula:
        if self.peek() == _EOF:
            raise self.fail("empty formula")
        f = self.until()
        tok = self.peek()
        if tok == ")":
            raise self.fail("unmatched ')'")
        if tok != _EOF:
            raise self.fail(f"expected an operator, found {tok!r}")
        return f

    def until(self) -> Formula:
        left = self.implies()
        if self.peek() == "U":
            self.i += 1
            return Until(left, self.until())
        return left

    def implies(self) -> Formula:
        left = self.disj()
        if self.peek() == "->":
            self.i += 1
            return Implies(left, self.implies())
        return left

    def disj(self) -> Formula:
        operands = [self.conj()]
        while self.peek() == "|":
            self.i += 1
            operands.append(self.conj())
        return Or(*operands) if len(operands) > 1 else operands[0]

    def conj(self) -> Formula:
        operands = [self.unary()]
        while self.peek() == "&":
            self.i += 1
            operands.append(self.unary())
        return And(*operands) if len(operands) > 1 else operands[0]

    def unary(self) -> Formula:
        ops = []
        while self.peek() in _UNARY_TOKENS:
            ops.append(_UNARY_TOKENS[self.peek()])
            self.i += 1
        f = self.atom()
        for op in reversed(ops):
            f = op(f)
        return f

    def atom(self) -> Formula:
        tok = self.peek()
        if tok == "(":
            self.i += 1
            f = self.until()
            if self.peek() != ")":
                if self.peek() == _EOF:
                    raise self.fail("expected ')'")
                raise self.fail(f"expected ')', found {self.peek()!r}")
            self.i += 1
            return f
        if tok == "true":
            self.i += 1
            return TRUE
        if tok == "false":
            self.i += 1
            return FALSE
        if tok == _EOF:
            raise self.fail("unexpected end of formula")
        if tok[0].islower() or tok[0] == "_":
            if self.props is not None and tok not in self.props:
                known = ", ".join(sorted(self.props)) or "none"
                raise self.fail(f"unknown proposition {tok!r} (known: {known})")
            self.i += 1
            return Prop(tok)
        raise self.fail(f"expected a formula, found {tok!r}")


def parse(text: str | Formula, props: Collection[str] | None = None) -> Formula:
    """Parse one formula.

    ``props``, when given, is the collection of allowed proposition names; any other name is
    an :class:`LTLSyntaxError` naming it at its column.  A :class:`Formula` is returned as it
    is (after the ``props`` check), so callers may pass either text or formulas.
    """
    allowed = None if props is None else frozenset(props)
    if isinstance(text, Formula):
        if allowed is not None:
            extra = sorted(propositions_of(text) - allowed)
            if extra:
                raise LTLSyntaxError(f"unknown proposition {extra[0]!r}")
        return text
    if not isinstance(text, str):
        raise TypeError(f"parse() expects a string, got {type(text).__name__}")
    try:
        return _Parser(text, allowed).formula()
    except LTLSyntaxError as err:
        err.text = text
        raise
    except RecursionError:
        raise LTLSyntaxError("formula is nested too deeply", 1, text=text) from None
