"""CLI commands of the learning agents (train, evaluate, report, record): being written."""


def register(sub, bench_sub) -> None:  # replaced by the issue-4 implementation
    return None
