"""LTL for doppler: pure Python (numpy only for the tables), imports nothing of the project.

* :mod:`.syntax` -- hash-consed formulas, simplifying constructors, ``parse`` and the
  canonical printer (``str(f)``; ``parse(str(f)) is f``).
* :mod:`.progression` -- ``progress`` (memoized), ``verdict``, the paper's rewards.
* :mod:`.anchored` -- ``anchored_verdict``, LTLDoG's evaluator (nested operators from step 0).
* :mod:`.normalform` -- the CNF progression keeps its results in (finite closures).
* :mod:`.samplers` -- LTL2Action's templates (``until``, ``eventually``, ``avoid``),
  enumeration, splits, and the paper's Maze2d task set.
* :mod:`.closure` -- the progression closure with its vectorized transition table.
* :mod:`.satisfaction_distance` -- how many labelled steps a formula is from being satisfied.
* :mod:`.graph` -- formula -> typed graph arrays for the R-GCN.
* :mod:`.taskfile` -- reading and writing task files.
"""

from .anchored import anchored_verdict
from .closure import ASSIGNMENT_MODES, SCHEMA, Closure, assignments_for, build_closure
from .graph import (
    EDGE_TYPES,
    OPERATOR_VOCABULARY,
    FormulaGraph,
    GraphBatch,
    batch_graphs,
    formula_graph,
    graph_vocabulary,
)
from .normalform import cnf
from .progression import (
    Verdict,
    clear_progress_cache,
    end_value,
    option_reward,
    progress,
    progress_naive,
    progress_trace,
    step_reward,
    verdict,
)
from .samplers import (
    MAZE2D_PROPOSITIONS,
    TEMPLATES,
    TaskSplit,
    enumerate_all,
    maze2d_task_set,
    sample,
    split,
)
from .satisfaction_distance import distance
from .syntax import (
    FALSE,
    TRUE,
    Always,
    And,
    Eventually,
    Formula,
    Implies,
    LTLSyntaxError,
    Next,
    Not,
    Or,
    Prop,
    Until,
    ast_height,
    formula_depth,
    parse,
    propositions_of,
    subformulas,
)
from .taskfile import Task, format_tasks, parse_tasks, read_tasks

__all__ = [
    "ASSIGNMENT_MODES",
    "EDGE_TYPES",
    "FALSE",
    "MAZE2D_PROPOSITIONS",
    "OPERATOR_VOCABULARY",
    "SCHEMA",
    "TEMPLATES",
    "TRUE",
    "Always",
    "And",
    "Closure",
    "Eventually",
    "Formula",
    "FormulaGraph",
    "GraphBatch",
    "Implies",
    "LTLSyntaxError",
    "Next",
    "Not",
    "Or",
    "Prop",
    "Task",
    "TaskSplit",
    "Until",
    "Verdict",
    "anchored_verdict",
    "assignments_for",
    "ast_height",
    "batch_graphs",
    "build_closure",
    "clear_progress_cache",
    "cnf",
    "distance",
    "end_value",
    "enumerate_all",
    "format_tasks",
    "formula_depth",
    "formula_graph",
    "graph_vocabulary",
    "maze2d_task_set",
    "option_reward",
    "parse",
    "parse_tasks",
    "progress",
    "progress_naive",
    "progress_trace",
    "propositions_of",
    "read_tasks",
    "sample",
    "split",
    "step_reward",
    "subformulas",
    "verdict",
]
