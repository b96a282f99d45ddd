"""proxsuite, pinned to its SSE build so that the same QP gives the same solution, bit for bit.

proxsuite ships SSE, AVX2 and AVX-512 builds and loads the widest one the CPU supports. Measured here
(docs/performance.md): the AVX2/AVX-512 builds return one of two solutions, about 1e-12 apart, for
bit-identical QP data, depending on where proxsuite's own heap buffers land; near a fall that difference
grows into different trial metrics, so trials were not reproducible. The SSE build is deterministic.
Set ``BALANCE_HARNESS_PROXSUITE=native`` to let proxsuite choose (faster cold solves, not reproducible).
Import ``proxsuite`` from here, before anything else imports it.
"""

from __future__ import annotations

import os
import sys
import types


def _import_proxsuite_sse() -> types.ModuleType:
    if os.environ.get("BALANCE_HARNESS_PROXSUITE", "sse") == "native" or "proxsuite" in sys.modules:
        import proxsuite as native

        return native
    fake = types.ModuleType("proxsuite.instructionset")
    fake.has_AVX512F = fake.has_AVX2 = lambda: False  # type: ignore[attr-defined]
    sys.modules["proxsuite.instructionset"] = fake
    try:
        import proxsuite as sse
    finally:
        del sys.modules["proxsuite.instructionset"]
    return sse


proxsuite = _import_proxsuite_sse()


def build_name() -> str:
    """Name of the loaded proxsuite extension (``proxsuite_pywrap`` is the SSE build)."""
    sub = getattr(proxsuite, "_submodule", None)
    return str(getattr(sub, "__name__", "unknown"))
