"""docs/FIGURES.md holds true: every figure it lists is still in its doc,
and what it cites is there and says the same.

Each row of FIGURES.md is `| figure | source |` under a `## <doc path>`
heading. The figure (or each of several, separated by " ; ") must occur in
that doc (backticks, bold marks and line breaks aside). The source's first
word says how it is checked:

  file `PATH` `KEY` ... [= VALUE]   PATH exists; each dotted KEY resolves in
                                    its JSON; VALUE, if given, equals the
                                    one KEY at the precision VALUE is
                                    written to ("…" in a string: its two
                                    ends match)
  file `PATH` `TEXT` ...            (PATH not JSON) PATH contains each TEXT
  column `PATH` `ABLATION`          the figure is a column heading of one
    [under `HEADING`]               table in the doc (in the text right
                                    under HEADING, if given, up to the next
                                    heading); every cell under it
                                    ("k/n · r [lo, hi]" or "r [lo, hi]")
                                    equals PATH's table for that ablation
  code `PATH` `NAME` ...            PATH exists and contains each NAME
  derived, command ...              every `PATH` named exists (a command's
                                    first word, if it is a repository path)

The "Removed" section is not checked. Besides the rows: every results file
under docs/eval, docs/reliability and docs/measured is cited by some row,
and docs/BENCHMARKS.md holds tests/bench/bench_notes.md,
tests/bench/scheduling_notes.md and tests/bench/openpi_notes.md word for
word (it is generated from them).
"""

import json
import math
import os
import re

import pytest

from gcvla_sim import stats

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
RESULTS_DIRS = ("docs/eval", "docs/reliability", "docs/measured")
TOP_DIRS = ("docs/", "sim/", "tests/", "models/", "client/", "server/",
            "deploy/", "scheduler/", "metrics/", "proto/")
KINDS = ("file", "column", "code", "derived", "command")


def read(path):
    with open(os.path.join(REPO, path), encoding="utf-8") as f:
        return f.read()


def normalized(text):
    """Markdown text as a reader sees it: no backticks or bold marks, one
    space for any run of whitespace."""
    return " ".join(text.replace("`", "").replace("**", "").split())


def split_row(line):
    """Cells of a Markdown table row; `|` inside backticks stays."""
    cells, cell, quoted = [], "", False
    for ch in line.strip().strip("|"):
        if ch == "`":
            quoted = not quoted
        if ch == "|" and not quoted:
            cells.append(cell.strip())
            cell = ""
        else:
            cell += ch
    cells.append(cell.strip())
    return cells


def figure_rows():
    """(line number, doc, figure, source) for every checked row."""
    rows, doc = [], None
    for number, line in enumerate(read("docs/FIGURES.md").splitlines(), 1):
        heading = re.match(r"^## (\S+\.md)\s*$", line)
        if heading:
            doc = heading.group(1)
            continue
        if line.startswith("## "):
            doc = None  # a section that lists no doc (Removed, ...)
            continue
        if doc is None or not line.startswith("|") or \
                re.match(r"^\|[-| ]+\|$", line):
            continue
        cells = split_row(line)
        if cells == ["figure", "source"]:
            continue
        assert len(cells) == 2, f"FIGURES.md:{number}: {cells}"
        rows.append((number, doc, cells[0], cells[1]))
    return rows


ROWS = figure_rows()


def row_id(row):
    return f"FIGURES.md:{row[0]}"


def quoted(source):
    return re.findall(r"`([^`]+)`", source)


def resolve(data, key):
    for part in key.split("."):
        if isinstance(data, list):
            data = data[int(part)]
        else:
            assert part in data, f"no key {part!r} (of {key!r})"
            data = data[part]
    return data


def check_value(actual, expected):
    if expected.startswith('"'):
        want = expected.strip('"')
        if "…" in want:
            head, tail = want.split("…")
            assert actual.startswith(head) and actual.endswith(tail), \
                (actual, want)
        else:
            assert actual == want, (actual, want)
        return
    decimals = len(expected.split(".")[1]) if "." in expected else 0
    assert isinstance(actual, (int, float)), actual
    assert math.isclose(round(actual, decimals), float(expected),
                        abs_tol=1e-9), f"{actual} is not {expected}"


def check_file(source):
    value = None
    if " = " in source:
        source, value = source.rsplit(" = ", 1)
    names = quoted(source)
    path, keys = names[0], names[1:]
    assert os.path.isfile(os.path.join(REPO, path)), f"no file {path}"
    if path.endswith(".json"):
        data = json.loads(read(path))
        found = [resolve(data, k) for k in keys]
        if value is not None:
            assert len(found) == 1, "a value needs exactly one key"
            check_value(found[0], value.strip())
    else:
        assert value is None, f"{path} is not JSON: no value to compare"
        text = read(path)
        for k in keys:
            assert k in text, f"{path} does not say {k!r}"


def section(text, heading):
    """The lines right under a Markdown heading, up to the next heading."""
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith("#") and
              normalized(line.lstrip("#")) == normalized(heading)]
    assert len(starts) == 1, f"{len(starts)} headings {heading!r}"
    body = []
    for line in lines[starts[0] + 1:]:
        if line.startswith("#"):
            break
        body.append(line)
    return "\n".join(body)


def tables(text):
    """Markdown tables of a doc as lists of rows of cells."""
    out, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(split_row(line))
        elif current:
            out.append(current)
            current = []
    return out


CELL = re.compile(r"^(?:(\d+)/(\d+) · )?(\d+\.\d) \[(\d+\.\d), (\d+\.\d)\]$")


def expected_cell(table, ablation, suite, task):
    """The results file's cell for one row of the doc's table: a task, a
    suite mean, the mean over suites, or a family pooled over its tasks
    ("reach | both reach tasks")."""
    if task == "mean over suites":
        return table["mean_over_suites"]["cells"][ablation]
    if task == "suite mean":
        return next(s for s in table["suites"]
                    if s["suite"] == suite)["cells"][ablation]
    rows = [t for t in table["tasks"] if t["suite"] == suite and
            t["task"] == task]
    if rows:
        return rows[0]["cells"][ablation]
    family = [t["cells"][ablation] for t in table["tasks"]
              if t["family"] == suite]
    assert family, f"no task, suite or family {suite!r} / {task!r}"
    k = sum(c["successes"] for c in family)
    n = sum(c["episodes"] for c in family)
    return {"successes": k, "episodes": n, "rate": k / n,
            "ci95": list(stats.wilson_interval(k, n))}


def check_column(doc, figure, source):
    path, ablation, *under = quoted(source)
    assert source.count(" under ") == len(under) <= 1, source
    table = json.loads(read(path))["table"]
    heading = normalized(figure)
    text = section(read(doc), under[0]) if under else read(doc)
    where = f"{doc} under {under[0]!r}" if under else doc
    matches = [t for t in tables(text)
               if heading in [normalized(c) for c in t[0]]]
    assert len(matches) == 1, \
        f"{len(matches)} tables in {where} have a column {heading!r}"
    rows = matches[0]
    col = [normalized(c) for c in rows[0]].index(heading)
    assert rows[0][:2] == ["suite", "task"], rows[0]
    assert re.match(r"^[-|: ]+$", "|".join(rows[1])) and len(rows) > 2, \
        f"{doc}: the table of {heading!r} has no body"
    for cells in rows[2:]:
        suite, task = normalized(cells[0]), normalized(cells[1])
        m = CELL.match(cells[col])
        assert m, f"{doc}: cell {cells[col]!r} ({suite}/{task})"
        want = expected_cell(table, ablation, suite, task)
        if m.group(1) is not None:
            assert (int(m.group(1)), int(m.group(2))) == \
                (want["successes"], want["episodes"]), (suite, task)
        got = [m.group(3), m.group(4), m.group(5)]
        assert got == [f"{100 * x:.1f}" for x in
                       [want["rate"]] + list(want["ci95"])], \
            (suite, task, got)


def check_paths(source):
    for name in quoted(source):
        first = name.split()[0]
        if first.startswith(TOP_DIRS) and "OUT" not in first and \
                "PKG" not in first:
            assert os.path.exists(os.path.join(REPO, first)), \
                f"no {first}"


@pytest.mark.parametrize("row", ROWS, ids=row_id)
def test_figure_is_in_its_doc_and_its_source_holds(row):
    _, doc, figure, source = row
    assert os.path.isfile(os.path.join(REPO, doc)), f"no doc {doc}"
    for one in figure.split(" ; "):
        assert normalized(one) in normalized(read(doc)), \
            f"{doc} no longer says {one!r}"
    kind = source.split()[0]
    rest = source[len(kind):].strip()
    kind = kind.rstrip(":")
    assert kind in KINDS, f"source kind {kind!r} is not one of {KINDS}"

    if kind == "file":
        check_file(rest)
    elif kind == "column":
        check_column(doc, figure, rest)
    elif kind == "code":
        names = quoted(rest)
        text = read(names[0])
        for name in names[1:]:
            assert name in text, f"{names[0]} has no {name!r}"
    else:
        check_paths(rest)


def test_every_results_file_is_cited():
    cited = set()
    for _, _, _, source in ROWS:
        cited.update(quoted(source))
    for folder in RESULTS_DIRS:
        for name in sorted(os.listdir(os.path.join(REPO, folder))):
            if name.endswith((".json", ".txt", ".log")):

                assert f"{folder}/{name}" in cited, \
                    f"{folder}/{name} backs no figure in docs/FIGURES.md"


@pytest.mark.parametrize("notes_file", ["tests/bench/bench_notes.md",
                                        "tests/bench/scheduling_notes.md",
                                        "tests/bench/openpi_notes.md"])
def test_benchmarks_md_holds_its_notes(notes_file):
    notes = read(notes_file).rstrip()
    assert notes in read("docs/BENCHMARKS.md"), \
        f"docs/BENCHMARKS.md is generated with {notes_file} " \
        "inside: edit the notes and apply the same change there"
