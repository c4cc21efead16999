"""The case table: unique ids, rows tested elsewhere really are, and docs/bad-input.md up to date."""

from __future__ import annotations

import ast
import importlib
import inspect

from .gen_doc import DOC, markdown
from .harness import CASES


def test_case_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))


def test_rows_tested_elsewhere_exist_and_assert_their_message():
    for c in (c for c in CASES if c.tested_in):
        path, name = c.tested_in.split("::")
        fn = getattr(importlib.import_module(path.split("/")[-1].removesuffix(".py")), name)
        strings = [n.value for n in ast.walk(ast.parse(inspect.getsource(fn))) if isinstance(n, ast.Constant)
                   and isinstance(n.value, str)]
        assert not c.expect or any(c.expect in s for s in strings), f"{c.id}: {name} does not check {c.expect!r}"


def test_doc_matches_cases():
    stale = "docs/bad-input.md is stale: python -m tests.bad_input.gen_doc > docs/bad-input.md"
    assert DOC.read_text() == markdown(), stale
