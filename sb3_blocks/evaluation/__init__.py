"""Evaluation: zero-shot suites, failure modes, videos, learning curves, attention maps."""

from sb3_blocks.evaluation.suite import (
    GENERALISATION,
    SUITES,
    TABLE1,
    EvaluationError,
    evaluate_suite,
    failure_mode,
    load_model,
    policy_for,
    run_episodes,
)

__all__ = [
    "GENERALISATION",
    "SUITES",
    "TABLE1",
    "EvaluationError",
    "evaluate_suite",
    "failure_mode",
    "load_model",
    "policy_for",
    "run_episodes",
]
