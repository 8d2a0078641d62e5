"""What the Monte-Carlo tests share: the size of their studies and the reproducible part of a
run's row. This file's folder is on ``sys.path`` (pytest puts a conftest's folder there)."""

SHORT = 0.3      # s: keeps every loop here at 300 steps
N = 4


def table(result):
    """Every run without its wall time: what must be reproducible."""
    return [{k: v for k, v in r.items() if k != "wall"} for r in result.rows]
