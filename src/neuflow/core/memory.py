"""Memory estimates, so that a huge input is refused with a number instead of an out-of-memory crash."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import torch

#: Peak memory of one fp32 inference per pixel of the (padded) network input, beyond the fixed cost
#: of the process, by family. NeuFlow v1: about 305 bytes per pixel between 384x512 and 768x1024
#: (peak resident set 328 MB and 508 MB), 237 at 1536x2048 (its global matching at 1/16 runs as fused
#: attention, which keeps no h*w x h*w matrix), rounded up to 340. NeuFlow v2: the part that grows
#: with the pixels, about 410-445 bytes per pixel between 512x704 and 768x1024, rounded up to 500;
#: its correlation volumes grow with the square (:data:`CORRELATION_BYTES`). Measured on one AMD EPYC
#: (Zen 3) core, random weights, batch 1.
BYTES_PER_PIXEL = {"neuflow_v1": 340, "neuflow_v2": 500}
#: NeuFlow v2's all-pairs correlation volumes (:func:`neuflow.models.correlation.correlation_volume`),
#: at 1/8 and at 1/16: ``(h*w)^2`` fp32 entries each, so 4 bytes per entry; they dominate from about
#: 768x1024 on (1.04 GB estimated, 0.96 GB measured above the fixed cost; 2000x3000: 35 GB).
CORRELATION_BYTES = 4


def inference_bytes(pairs: int, height: int, width: int, architecture: str = "neuflow_v1") -> int:
    """Estimated peak memory of running ``pairs`` image pairs of ``height x width`` through a network
    of the ``architecture`` family (``"neuflow_v1"`` or ``"neuflow_v2"``).

    Example:
        >>> inference_bytes(1, 768, 1024, "neuflow_v2") > 3 * inference_bytes(1, 768, 1024)
        True
    """
    if architecture not in BYTES_PER_PIXEL:
        raise ValueError(f"architecture must be one of {sorted(BYTES_PER_PIXEL)}, got {architecture!r}")
    h = -(-height // 16) * 16
    w = -(-width // 16) * 16
    per_pair = h * w * BYTES_PER_PIXEL[architecture]
    if architecture == "neuflow_v2":
        n8, n16 = (h // 8) * (w // 8), (h // 16) * (w // 16)
        per_pair += CORRELATION_BYTES * (n8 * n8 + n16 * n16)
    return pairs * per_pair


#: Peak memory of the variational stage after the network (:mod:`neuflow.flow.variational`), which runs
#: at the input size: its pyramid keeps two grey frames and a flow per level (16 bytes per pixel of each
#: level), and OpenCV's refinement of the finest level takes about this much per pixel on top: one pair
#: measured 164-183 bytes per input pixel in all, 1 to 9 MP, default pyramid, one AMD EPYC (Zen 3)
#: core. A flow leading out of the frame extends the frames by up to 25 % a side (up to 2.25 times more).
REFINE_BYTES_PER_PIXEL = 160
_PYRAMID_BYTES_PER_PIXEL = 16


def refine_bytes(pairs: int, levels: Sequence[tuple[int, int]]) -> int:
    """Estimated peak memory of the variational stage for ``pairs`` flows whose pyramid has the
    ``(h, w)`` ``levels``, finest last (:func:`neuflow.flow.variational.pyramid_sizes`): the grey
    frames of every pair and their float RGB product (16 bytes per pixel per frame), the flows in
    and out (16 per pixel per pair), and one pair's pyramid and refinement at a time."""
    h, w = levels[-1]
    return ((pairs + 1) * 16 + pairs * 16) * h * w + REFINE_BYTES_PER_PIXEL * h * w \
        + _PYRAMID_BYTES_PER_PIXEL * sum(a * b for a, b in levels)


#: Where the cgroup file systems are mounted, and this process's list of cgroups (module constants:
#: tests point them at a fake tree).
CGROUP_ROOT = Path("/sys/fs/cgroup")
SELF_CGROUP = Path("/proc/self/cgroup")
#: A cgroup v1 limit at or above this means "no limit" (the kernel shows about 2**63).
_NO_LIMIT = 2**60


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())  # v2's "max" (no limit) is not a number: None
    except (OSError, ValueError):
        return None


def _headroom(folder: Path, version: int) -> int | None:
    """What the cgroup ``folder`` still allows: its limit less its usage without the inactive page
    cache (which the kernel reclaims before it refuses memory); None without a limit."""
    names = (("memory.max", "memory.current", "inactive_file") if version == 2 else
             ("memory.limit_in_bytes", "memory.usage_in_bytes", "total_inactive_file"))
    limit, usage = _read_int(folder / names[0]), _read_int(folder / names[1])
    if limit is None or limit >= _NO_LIMIT or usage is None:
        return None
    inactive = 0
    try:
        for line in (folder / "memory.stat").read_text().splitlines():
            key, _, value = line.partition(" ")
            if key == names[2] and value.strip().isdigit():
                inactive = int(value)
    except OSError:
        pass
    return max(0, limit - max(0, usage - inactive))


def cgroup_available_bytes() -> int | None:
    """Memory the cgroups of this process (a container's limit, a systemd slice's) still allow: the
    least, over its memory cgroup and their ancestors, of the limit less the usage (cgroup v2
    ``memory.max`` and ``memory.current``; v1 ``memory.limit_in_bytes`` and ``memory.usage_in_bytes``),
    the inactive page cache counted as free; None where no limit is set or none can be read."""
    try:
        lines = SELF_CGROUP.read_text().splitlines()
    except OSError:
        return None
    found = []
    for line in lines:
        hierarchy, _, rest = line.partition(":")
        controllers, _, relative = rest.partition(":")
        if hierarchy == "0" and controllers == "":  # v2, or the unified part of a hybrid layout
            mounts = [(CGROUP_ROOT, 2), (CGROUP_ROOT / "unified", 2)]
        elif "memory" in controllers.split(","):
            mounts = [(CGROUP_ROOT / "memory", 1)]
        else:
            continue
        for mount, version in mounts:
            folder = Path(os.path.normpath(mount / relative.strip().lstrip("/")))
            if not folder.is_dir() or not folder.is_relative_to(mount):
                folder = mount  # in a cgroup namespace the process's own cgroup is the mount's root
            for parent in (folder, *folder.parents):
                headroom = _headroom(parent, version)
                if headroom is not None:
                    found.append(headroom)
                if parent == mount:
                    break
    return min(found) if found else None


def available_bytes(device: torch.device) -> int | None:
    """Memory that can still be allocated on ``device`` (None if unknown): on the CPU the host's
    available memory or what the process's cgroups still allow (:func:`cgroup_available_bytes`),
    whichever is less."""
    if device.type == "cuda":
        free, _ = torch.cuda.mem_get_info(device)
        return int(free)
    limits = [host_available_bytes(), cgroup_available_bytes()]  # a container's limit is below the host's
    known = [n for n in limits if n is not None]
    return min(known) if known else None


def host_available_bytes() -> int | None:
    """The host's available memory (``MemAvailable`` of /proc/meminfo, else the free pages), or None."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def gib(n: int) -> str:
    return f"{n / 2**30:.1f} GiB"
