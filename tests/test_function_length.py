"""Functions of more than 100 lines only where they are declarative tables (issue 20)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LIMIT = 100

# the declarative tables allowed to be longer: the protobuf schema occdata builds (a list of message and field
# declarations) and a command's options (one add_argument each)
TABLES = {
    ("occdata/formats/waymo_protos.py", "_file_descriptor"),
    ("occdata/cli/convert_waymo.py", "add_parser"),
}


def long_functions() -> set[tuple[str, str]]:
    found = set()
    for folder in ("occdata", "converters"):
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    if node.end_lineno - node.lineno + 1 > LIMIT:
                        found.add((path.relative_to(REPO).as_posix(), node.name))
    return found


def test_only_declarative_tables_exceed_100_lines():
    assert long_functions() - TABLES == set()


def test_the_allowed_tables_still_exist():
    # an entry that no longer needs its exemption is removed from TABLES, so the list stays true
    assert TABLES <= long_functions()
