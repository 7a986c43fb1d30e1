"""What bounds the figures: kernels per step of a compiled time loop, read from XLA's optimised HLO."""

from __future__ import annotations

import re


FREE_OPS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}


def body_ops(lines: list[str], body: str) -> tuple[dict, list]:
    """The kernel opcodes of computation ``body`` and the ``(body, trip count)`` of the loops in it."""
    start = next((i for i, line in enumerate(lines) if line.startswith(f"%{body} ")), None)
    opcodes: dict[str, int] = {}
    nested = []
    if start is None:
        return opcodes, nested
    for line in lines[start + 1:]:
        if line.startswith("}"):
            break
        m = re.match(r"\s*(?:ROOT )?%\S+ = .*? ([a-z][a-z0-9\-]*)\(", line)
        callee = re.search(r"to_apply=%([\w.\-]+)", line) if m and m.group(1) == "call" else None
        if callee:  # an outlined computation runs its own kernels (and loops) in place
            ops, loops = body_ops(lines, callee.group(1))
            for k, n in ops.items():
                opcodes[k] = opcodes.get(k, 0) + n
            nested += loops
            continue
        if m and m.group(1) not in FREE_OPS:
            opcodes[m.group(1)] = opcodes.get(m.group(1), 0) + 1
        loop = re.search(r'body=%([\w.\-]+).*?"known_trip_count":\{"n":"(\d+)"\}', line)
        if loop:
            nested.append((loop.group(1), int(loop.group(2))))
    return opcodes, nested


def loop_kernels(hlo_text: str) -> dict:
    """The ``while`` loop of an optimised HLO module with the largest known trip count (the time loop of
    a rollout): its trip count and the instructions of its body that run as kernels (thunks) — every
    instruction but parameters, tuple plumbing, constants and bitcasts, an outlined call counted as its
    callee's kernels, a nested loop or conditional as one.  ``inner``: the same for the one loop nested in that body (a blocked
    time loop), else None; ``kernels_per_iteration``: what one iteration runs, the nested loop's
    kernels included.  The kernels per step are ``kernels_per_iteration · trip_count / steps``.  Zero
    kernels when no such loop is found."""
    loops = re.findall(r'body=%([\w.\-]+).*?"known_trip_count":\{"n":"(\d+)"\}', hlo_text)
    if not loops:
        return {"trip_count": 0, "kernels": 0, "opcodes": {}}
    body, trips = max(loops, key=lambda b: int(b[1]))
    lines = hlo_text.split("\n")
    opcodes, nested = body_ops(lines, body)
    out = {"trip_count": int(trips), "kernels": sum(opcodes.values()), "opcodes": opcodes}
    if any(line.startswith(f"%{body} ") for line in lines):
        inner = None
        if len(nested) == 1:
            ops, _ = body_ops(lines, nested[0][0])
            inner = {"trip_count": nested[0][1], "kernels": sum(ops.values()), "opcodes": ops}
        out["inner"] = inner
        out["kernels_per_iteration"] = out["kernels"] + (inner["kernels"] * inner["trip_count"] - 1 if inner else 0)
    return out


def kernels_per_step(loop: dict, steps: int) -> float:
    """Kernels per RK4 step of a time loop read by :func:`loop_kernels` over ``steps`` steps."""
    return loop.get("kernels_per_iteration", loop["kernels"]) * loop["trip_count"] / steps
