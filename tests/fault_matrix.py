"""Rows of the fault matrix, recorded by the tests that check them, printed at the end of the run."""

RESULTS: list = []


def record(fault: str, expected: str, observed: str, ok: bool):
    RESULTS.append((fault, expected, observed, "pass" if ok else "FAIL"))
    return ok


def table() -> str:
    rows = [("fault", "expected", "observed", "pass")] + sorted(RESULTS)
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    line = lambda r: "| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |"
    return "\n".join([line(rows[0]), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in rows[1:]])
