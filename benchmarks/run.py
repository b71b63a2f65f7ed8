"""Regenerate benchmarks/RESULTS.md (with results.json and latency.json) on this machine.

Usage: .venv/bin/python benchmarks/run.py     (takes a few minutes; needs jackd for the
latency rows: they start their own servers, see latency.py)
"""

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from undertone.cli.main import main  # noqa: E402
import latency  # noqa: E402


def _append(path: str, text: str) -> None:
    with open(path) as f:
        body = f.read()
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(body.rstrip("\n") + "\n\n" + text)
    os.replace(tmp, path)


def _other_machines(folder: str) -> str:
    """A section naming the earlier runs kept in ``folder`` (one RESULTS.md each, from
    other machines), by their "Machine:" line, so this file never hides them."""
    if not os.path.isdir(folder):
        return ""
    lines = []
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".md"):
            continue
        with open(os.path.join(folder, name)) as f:
            machine = next((ln.strip() for ln in f if ln.startswith("Machine:")), "Machine: ?")
        lines.append(f"- [{name}](hosts/{name}): {machine[len('Machine:'):].strip()}")
    if not lines:
        return ""
    return ("## Other machines\n\nThe same benchmark run on other machines (copies of their "
            "RESULTS.md, kept as they were written):\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    argparse.ArgumentParser(
        description="Regenerate benchmarks/RESULTS.md, results.json and latency.json on this "
                    "machine: `undertone bench` in full, then the JACK latency rows (a few "
                    "minutes; the latency rows need jackd).").parse_args()
    results = os.path.join(HERE, "RESULTS.md")
    status = main(["bench", "--json", os.path.join(HERE, "results.json"),
                   "--markdown", results])
    if status != 0:
        sys.exit(status)
    try:
        rows = latency.measure()
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    print(latency.table(rows))
    latency.write_json(os.path.join(HERE, "latency.json"), rows)
    _append(results, latency.markdown(rows))
    others = _other_machines(os.path.join(HERE, "hosts"))
    if others:
        _append(results, others)
