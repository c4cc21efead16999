"""Every bad input of issue 8, tried on the Python API and on each CLI command.

Each ``test_*`` module holds cases: test functions decorated with :func:`.harness.case`, which
records the row of the table (entry point, bad input, outcome, expected message) that
``docs/bad-input.md`` is generated from (:mod:`.gen_doc`). Each case asserts the one-line message
(its ``expect`` text must appear in it), the exception type or the CLI's exit code, and that no
output or temporary file was left (files written completely before the error are named in the case).
Fixtures come from ``conftest.py``: ``ctx`` (the shared inputs), ``c`` (the case), ``enospc``.

CLI commands run in-process through :func:`neuflow.cli.main`. Huge images are tried in a child
process whose address space is capped (RLIMIT_AS, :mod:`.huge_child`), so a tool that tries to
allocate them fails there instead of swapping the machine. A full disk is simulated by an
``os.fsync`` that fails with ENOSPC (the atomic writers fsync before renaming) and by a real
file-size limit (RLIMIT_FSIZE, EFBIG), which reaches every writer, OpenCV's video writer included.
"""
