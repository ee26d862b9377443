"""Reference material for the LTL tests, written independently of doppler_cli.ltl.

Raw formulas are nested tuples (``("prop", "p0")``, ``("U", a, b)``, ...) that the tests
evaluate directly by the semantics, and render to fully parenthesized text for the parser.
"""

from __future__ import annotations

from hypothesis import strategies as st

PROPS = ("p0", "p1", "p2")

_LEAVES = st.one_of(
    st.sampled_from([("prop", p) for p in PROPS]),
    st.sampled_from([("true",), ("false",)]),
)


def _extend(children: st.SearchStrategy) -> st.SearchStrategy:
    unary = st.tuples(st.sampled_from(["not", "X", "F", "G"]), children)
    binary = st.tuples(st.sampled_from(["and", "or", "implies", "U"]), children, children)
    return st.one_of(unary, binary)


RAW_FORMULAS = st.recursive(_LEAVES, _extend, max_leaves=8)
# without true/false leaves: the strategy for the tests that reach the end position via X
RAW_NO_CONSTANTS = st.recursive(
    st.sampled_from([("prop", p) for p in PROPS]), _extend, max_leaves=8
)
TRACES = st.lists(st.frozensets(st.sampled_from(PROPS)), min_size=0, max_size=6)

_ASSIGNMENTS = [frozenset(p for i, p in enumerate(PROPS) if m >> i & 1) for m in range(8)]
SHORT_TRACES = [[a] for a in _ASSIGNMENTS] + [[a, b] for a in _ASSIGNMENTS for b in _ASSIGNMENTS]


def render(raw: tuple) -> str:
    """Fully parenthesized text, using the parser's alternative spellings now and then."""
    op = raw[0]
    if op == "prop":
        return raw[1]
    if op in ("true", "false"):
        return op
    if op == "not":
        return f"!({render(raw[1])})"
    if op in ("X", "F", "G"):
        return f"{op}({render(raw[1])})"
    sym = {"and": "&", "or": "|", "implies": "->", "U": "U"}[op]
    return f"({render(raw[1])}) {sym} ({render(raw[2])})"


def holds(raw: tuple, trace: list, i: int) -> bool:
    """Finite-trace semantics over positions 0..n-1 of ``trace`` plus an empty end position
    n: propositions are false at n, ``X a`` at i holds iff i < n and ``a`` holds at i + 1
    (so ``X`` at n fails, but ``X a`` at n - 1 judges ``a`` at n), and ``U``/``F``/``G``
    quantify over the positions i..n-1 (so at n ``U``/``F`` fail and ``G`` holds).
    Restricted to positions < n and formulas without ``X`` this is textbook LTLf; it is the
    meaning of a formula on the empty trace (position 0 = n), which LTLf leaves undefined."""
    n = len(trace)
    op = raw[0]
    if op == "prop":
        return i < n and raw[1] in trace[i]
    if op == "true":
        return True
    if op == "false":
        return False
    if op == "not":
        return not holds(raw[1], trace, i)
    if op == "and":
        return holds(raw[1], trace, i) and holds(raw[2], trace, i)
    if op == "or":
        return holds(raw[1], trace, i) or holds(raw[2], trace, i)
    if op == "implies":
        return (not holds(raw[1], trace, i)) or holds(raw[2], trace, i)
    if op == "X":
        return i < n and holds(raw[1], trace, i + 1)
    if op == "F":
        return any(holds(raw[1], trace, j) for j in range(i, n))
    if op == "G":
        return all(holds(raw[1], trace, j) for j in range(i, n))
    if op == "U":
        return any(
            holds(raw[2], trace, j) and all(holds(raw[1], trace, k) for k in range(i, j))
            for j in range(i, n)
        )
    raise AssertionError(op)


def ltlf_holds(raw: tuple, trace: list, i: int) -> bool:
    """Textbook LTLf (De Giacomo & Vardi) on a non-empty trace, positions 0..n-1, strong X."""
    n = len(trace)
    op = raw[0]
    if op == "prop":
        return raw[1] in trace[i]
    if op == "true":
        return True
    if op == "false":
        return False
    if op == "not":
        return not ltlf_holds(raw[1], trace, i)
    if op == "and":
        return ltlf_holds(raw[1], trace, i) and ltlf_holds(raw[2], trace, i)
    if op == "or":
        return ltlf_holds(raw[1], trace, i) or ltlf_holds(raw[2], trace, i)
    if op == "implies":
        return (not ltlf_holds(raw[1], trace, i)) or ltlf_holds(raw[2], trace, i)
    if op == "X":
        return i + 1 < n and ltlf_holds(raw[1], trace, i + 1)
    if op == "F":
        return any(ltlf_holds(raw[1], trace, j) for j in range(i, n))
    if op == "G":
        return all(ltlf_holds(raw[1], trace, j) for j in range(i, n))
    if op == "U":
        return any(
            ltlf_holds(raw[2], trace, j) and all(ltlf_holds(raw[1], trace, k) for k in range(i, j))
            for j in range(i, n)
        )
    raise AssertionError(op)


def degenerate(raw: tuple) -> bool:
    """True if some temporal operator of ``raw`` has an operand that is constant (the same
    truth value at every position of every trace of length 1 or 2).  The constructors
    simplify some such operators away (``G false = false``, ``a U true = true``,
    ``false U a = a``), which is sound at every position of a trace but not on the empty end
    position, where ``F``/``U`` fail and ``G`` holds."""
    if raw[0] in ("X", "F", "G", "U"):
        for operand in raw[1:]:
            values = {holds(operand, t, i) for t in SHORT_TRACES for i in range(len(t))}
            if len(values) == 1:
                return True
    return any(degenerate(c) for c in raw[1:] if isinstance(c, tuple))


def has_next(raw: tuple) -> bool:
    return raw[0] == "X" or any(has_next(c) for c in raw[1:] if isinstance(c, tuple))
