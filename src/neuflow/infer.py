"""The library behind ``neuflow infer`` and ``neuflow demo``.

:func:`run_infer` estimates the flow between consecutive frames of two images, a folder or glob
of frames (natural sort), a video file or a camera, and writes the selected outputs. Every frame
goes through the network once (:class:`~neuflow.api.FlowStream`); every file is written atomically.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Iterator, Literal

import cv2
import numpy as np
import torch
from tqdm import tqdm

from . import checkpoint
from ._fileio import OutputError, atomic_path
from .api import FlowStream, estimate_flow
from .errors import FileFormatError, InputError, MissingFileError
from .io import read_flow, read_image, write_flow, write_image
from .metrics import flow_metrics
from .models import NeuFlow
from .precision import resolve_device
from .viz import demo_figure, draw_arrows, flow_to_color

#: Output kinds: Middlebury .flo, KITTI 16-bit PNG, NumPy .npy, colour PNG, frame|flow MP4.
OUTPUT_FORMATS = ("flo", "kitti", "npy", "color", "mp4")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")
_SUFFIX = {"flo": ".flo", "kitti": "_kitti.png", "npy": ".npy", "color": "_color.png"}
_MAX_READ_FAILURES = 10  # consecutive failed reads after which a video or camera counts as ended


@dataclass(frozen=True)
class InferConfig:
    """Everything ``neuflow infer`` can be asked to do.

    Attributes:
        inputs: two image files; a folder; a glob pattern; a list of frames; a video file; or a
            camera index ("0").
        output_dir: folder for the outputs (created if needed).
        formats: subset of :data:`OUTPUT_FORMATS`. Per pair ``<frame0>.flo``, ``<frame0>_kitti.png``,
            ``<frame0>.npy``, ``<frame0>_color.png``; for the whole run ``flow.mp4`` (frame | flow).
        weights: checkpoint for the PyTorch backend (None = the bundled default weights).
        onnx: an ONNX file from ``neuflow export onnx``; runs with ONNX Runtime instead of PyTorch.
        backend: ``"auto"`` (default): ONNX Runtime if ``onnx`` is given; else OpenVINO on the CPU
            when it is installed and the input has at least :data:`AUTO_OPENVINO_MIN_FRAMES` frames
            or is a camera (its few seconds of compilation pay off after that); else PyTorch. Or
            ``"torch"``, ``"openvino"``, ``"onnxruntime"`` (needs ``onnx``).
        device, precision, output, max_side, scale, padding: as :func:`neuflow.estimate_flow`.
        batch_size: frame pairs per network call.
        max_radius: fixed colour-wheel radius in pixels (None = per image) for colour PNGs and MP4.
        arrows: draw flow arrows on the colour images.
        skip_existing: skip pairs whose outputs all exist (and an existing MP4).
        resize_frames: resize frames whose size differs from the first frame (else an error).
        on_bad_frame: "stop" (error) or "skip" (warn, count, go on) for unreadable frames.
        max_frames: stop after this many frames (for cameras).
        fps: frame rate of the MP4 (default: the video's, else 10).
        progress: show a progress bar.
    """

    inputs: tuple[str, ...]
    output_dir: Path
    formats: tuple[str, ...] = ("flo",)
    weights: str | None = None
    onnx: str | None = None
    backend: str = "auto"
    device: str | None = None
    precision: str = "auto"
    output: str = "full"
    max_side: int | None = None
    scale: float | None = None
    padding: str = "sintel"
    batch_size: int = 1
    max_radius: float | None = None
    arrows: bool = False
    skip_existing: bool = False
    resize_frames: bool = False
    on_bad_frame: Literal["stop", "skip"] = "stop"
    max_frames: int | None = None
    fps: float | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "output_dir", Path(self.output_dir))
        object.__setattr__(self, "inputs", tuple(str(i) for i in self.inputs))


@dataclass
class InferSummary:
    """What :func:`run_infer` did: pairs computed, pairs skipped as existing, unreadable frames, files."""

    pairs: int = 0
    skipped: int = 0
    bad_frames: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class _Frame:
    name: str  # outputs of the pair starting here are named after it
    where: str  # the file, or "video V frame N", for messages
    image: np.ndarray | None  # RGB uint8 [H, W, 3], None if unreadable
    error: str = ""


@dataclass
class _Source:
    frames: Iterator[_Frame]
    total: int | None
    fps: float | None
    pair_only: bool = False  # two images: an unreadable one is always an error


def natural_key(text: str) -> list[Any]:
    """Sort key that orders ``frame2`` before ``frame10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def _image_frames(paths: list[Path]) -> Iterator[_Frame]:
    for path in paths:
        try:
            yield _Frame(path.stem, str(path), read_image(path))
        except FileFormatError as exc:
            yield _Frame(path.stem, str(path), None, str(exc))


def _capture_frames(cap: cv2.VideoCapture, prefix: str, total: int | None,
                    what: str) -> Iterator[_Frame]:
    index, failures = 0, 0
    try:
        while total is None or index < total:
            ok, frame = cap.read()
            name, where = f"{prefix}_{index:06d}", f"{what} frame {index}"
            if ok:
                failures = 0
                yield _Frame(name, where, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            elif total is None or failures >= _MAX_READ_FAILURES:
                if total is not None:
                    warnings.warn(f"{what}: stopped at frame {index} of {total}: {failures} frames in a row unreadable")
                return
            else:
                failures += 1
                yield _Frame(name, where, None, f"{where} cannot be decoded")
            index += 1
    finally:
        cap.release()


def _open_source(inputs: tuple[str, ...]) -> _Source:
    if not inputs:
        raise InputError("no input given: pass two images, a folder, a glob, a video file or a camera index")
    if len(inputs) == 1:
        spec = inputs[0]
        if spec.isdigit():
            cap = cv2.VideoCapture(int(spec))
            if not cap.isOpened():
                raise InputError(f"cannot open camera {spec}")
            return _Source(_capture_frames(cap, f"camera{spec}", None, f"camera {spec}"), None,
                           cap.get(cv2.CAP_PROP_FPS) or None)
        path = Path(spec)
        if path.is_dir():
            paths = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS),
                           key=lambda p: natural_key(p.name))
            if len(paths) < 2:
                raise InputError(f"folder {path} holds {len(paths)} image(s) ({', '.join(IMAGE_EXTENSIONS)}); "
                                 "need at least 2 frames")
            return _Source(_image_frames(paths), len(paths), None)
        if glob.has_magic(spec):
            paths = sorted((Path(p) for p in glob.glob(spec) if Path(p).is_file()), key=lambda p: natural_key(str(p)))
            if len(paths) < 2:
                raise InputError(f"pattern {spec!r} matches {len(paths)} file(s); need at least 2 frames")
            return _Source(_image_frames(paths), len(paths), None)
        if not path.exists():
            raise MissingFileError(f"input not found: {path}")
        if path.suffix.lower() not in VIDEO_EXTENSIONS:
            raise InputError(f"one input file must be a video ({', '.join(VIDEO_EXTENSIONS)}), got {path}; "
                             "for images pass two files, a folder or a glob")
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise FileFormatError(f"cannot open video {path}: not a video, or a codec OpenCV cannot decode")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        return _Source(_capture_frames(cap, path.stem, count if count > 0 else None, f"video {path}"),
                       count if count > 0 else None, cap.get(cv2.CAP_PROP_FPS) or None)
    paths = [Path(p) for p in inputs]
    for path in paths:
        if path.is_dir():
            raise InputError(f"{path} is a folder: pass one folder on its own, or image files")
        if not path.is_file():
            raise MissingFileError(f"input image not found: {path}")
    stems = [p.stem for p in paths]
    if len(set(stems)) != len(stems):
        raise InputError("input images must have distinct file names (outputs are named after them); "
                         f"got {', '.join(sorted({s for s in stems if stems.count(s) > 1}))} more than once")
    return _Source(_image_frames(paths), len(paths), None, pair_only=len(paths) == 2)


def _check_output_dir(folder: Path) -> None:
    probe = folder / f".neuflow-write-test-{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.touch()
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"cannot write to output folder {folder}: {exc.strerror or exc}") from exc


INFER_BACKENDS = ("auto", "torch", "openvino", "onnxruntime")
#: ``backend="auto"`` compiles with OpenVINO from this many frames on (or for a camera): the 2-4 s
#: of compilation are paid back after about 50 frames at 384x512 (40 ms saved per frame).
AUTO_OPENVINO_MIN_FRAMES = 50


def _check_backend(config: InferConfig) -> None:
    if config.backend not in INFER_BACKENDS:
        raise InputError(f"backend must be one of {', '.join(INFER_BACKENDS)}, got {config.backend!r}")
    if config.backend != "auto" and (config.backend == "onnxruntime") != (config.onnx is not None):
        raise InputError("--backend onnxruntime and --onnx FILE go together")


def _resolve_infer_backend(config: InferConfig, source: _Source) -> str:
    """The backend ``run_infer`` uses (see :attr:`InferConfig.backend`)."""
    from .api import openvino_available

    _check_backend(config)
    if config.backend != "auto":
        return config.backend
    if config.onnx is not None:
        return "onnxruntime"
    long_run = source.total is None or source.total >= AUTO_OPENVINO_MIN_FRAMES  # cameras: unknown length
    on_cpu = resolve_device(config.device).type == "cpu"
    return "openvino" if on_cpu and long_run and openvino_available() else "torch"


def load_backend(*, weights: str | None = None, onnx: str | None = None, device: str | None = None) -> Any:
    """The model ``neuflow infer`` runs: a NeuFlow from ``weights``, or an ONNX Runtime model from ``onnx``."""
    if onnx is not None:
        if weights is not None:
            raise InputError("give --weights (PyTorch) or --onnx (ONNX Runtime), not both")
        from .export import OnnxFlowModel

        return OnnxFlowModel(onnx)
    return checkpoint.load_model(weights, device=resolve_device(device))


class _Writer:
    """Writes the outputs of each pair, and the MP4 of the whole run (renamed into place at the end)."""

    def __init__(self, config: InferConfig, fps: float | None, summary: InferSummary,
                 stack: contextlib.ExitStack) -> None:
        self.config, self.summary, self.stack = config, summary, stack
        self.per_pair = [f for f in config.formats if f != "mp4"]
        self.video_path = config.output_dir / "flow.mp4"
        self.want_video = "mp4" in config.formats and not (config.skip_existing and self.video_path.exists())
        self.fps = config.fps or fps or 10.0
        self._video: cv2.VideoWriter | None = None
        self._video_frames = 0

    def targets(self, name: str) -> dict[str, Path]:
        return {f: self.config.output_dir / f"{name}{_SUFFIX[f]}" for f in self.per_pair}

    def skip(self, name: str) -> bool:
        """True if the pair starting at frame ``name`` need not be computed."""
        return (self.config.skip_existing and not self.want_video
                and all(p.exists() for p in self.targets(name).values()))

    def write(self, name: str, image0: np.ndarray, flow: np.ndarray) -> None:
        color = None
        if "color" in self.config.formats or self.want_video:
            color = flow_to_color(flow, max_radius=self.config.max_radius)
            if self.config.arrows:
                color = draw_arrows(color, flow, step=max(8, min(flow.shape[:2]) // 24))
        for fmt, path in self.targets(name).items():
            if fmt == "color":
                write_image(path, color)
            else:
                write_flow(path, flow)
            self.summary.files.append(path)
        if self.want_video:
            self._frame(np.concatenate((image0, color), axis=1))
        self.summary.pairs += 1

    def _frame(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)))  # even sides for the encoder
        if self._video is None:
            # On success the stack releases the writer, then renames the file into place;
            # on an error it releases it and removes the temporary file.
            tmp = self.stack.enter_context(atomic_path(self.video_path))
            self.stack.push(lambda exc_type, *_: self._check_video(tmp) if exc_type is None else None)
            video = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (rgb.shape[1], rgb.shape[0]))
            self.stack.callback(video.release)
            if not video.isOpened():
                raise OutputError(f"cannot write {self.video_path}: OpenCV has no mp4v encoder here")
            self._video = video
            self.summary.files.append(self.video_path)
        self._video.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self._video_frames += 1

    def _check_video(self, tmp: Path) -> None:
        """After the writer is released: OpenCV ignores write errors, so count what was stored."""
        cap = cv2.VideoCapture(str(tmp))
        try:
            stored = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
        finally:
            cap.release()
        if stored != self._video_frames:
            raise OutputError(f"cannot write {self.video_path}: the video is incomplete ({stored} of "
                              f"{self._video_frames} frames stored; is the disk full?)")


def run_infer(config: InferConfig, *, model: Any = None) -> InferSummary:
    """Run ``neuflow infer``: flows between consecutive frames, written as ``config.formats``.

    Args:
        config: what to read, how to run and what to write.
        model: an already loaded model (else loaded from ``config.weights`` / ``config.onnx``).

    Returns:
        an :class:`InferSummary`.

    Raises:
        MissingFileError, InputError, FileFormatError, OutputError: bad inputs or outputs; the
        message names the file. Outputs written before the error are complete files.
    """
    bad = [f for f in config.formats if f not in OUTPUT_FORMATS]
    if bad or not config.formats:
        raise InputError(f"output formats must be among {', '.join(OUTPUT_FORMATS)}, got {list(config.formats)}")
    if config.on_bad_frame not in ("stop", "skip"):
        raise InputError(f"on_bad_frame must be 'stop' or 'skip', got {config.on_bad_frame!r}")
    if config.batch_size < 1:
        raise InputError(f"batch size must be >= 1, got {config.batch_size}")
    _check_backend(config)
    source = _open_source(config.inputs)
    _check_output_dir(config.output_dir)
    backend = _resolve_infer_backend(config, source)
    if model is None:
        model = load_backend(weights=config.weights, onnx=config.onnx if backend == "onnxruntime" else None,
                             device=config.device)
    stream = FlowStream(model, device=config.device, precision=config.precision, output=config.output,
                        max_side=config.max_side, scale=config.scale, padding=config.padding,
                        backend="openvino" if backend == "openvino" else "torch")
    summary = InferSummary()
    buffer: list[tuple[str, np.ndarray]] = []
    last: tuple[str, np.ndarray] | None = None  # the frame before ``buffer`` in the stream
    size: tuple[int, int] | None = None

    def flush(reset: bool = False) -> None:
        nonlocal last
        if buffer and (last is not None or len(buffer) > 1):  # a lone first frame makes no pair
            flows = stream.push_many([img for _, img in buffer])
            frame0s = ([last] if last is not None else []) + buffer[:-1]
            for (name0, img0), flow in zip(frame0s, flows):
                writer.write(name0, img0, flow)
            last = buffer[-1]
        buffer.clear()
        if reset:
            stream.reset()
            last = None

    totals = [n for n in (config.max_frames, source.total) if n is not None]
    with contextlib.ExitStack() as stack:
        writer = _Writer(config, source.fps, summary, stack)
        bar = stack.enter_context(tqdm(total=min(totals) if totals else None, unit="frame",
                                       disable=not config.progress, leave=False))
        for count, frame in enumerate(source.frames):
            if config.max_frames is not None and count >= config.max_frames:
                break
            bar.update(1)
            image = frame.image
            if image is None:
                if config.on_bad_frame == "stop" or source.pair_only:
                    raise FileFormatError(frame.error if source.pair_only else
                                          f"{frame.error} (pass --on-bad-frame skip to skip unreadable frames)")
                warnings.warn(f"skipping unreadable frame: {frame.error}")
                summary.bad_frames.append(frame.where)
                flush(reset=True)
                continue
            if size is None:
                size = image.shape[:2]
            elif image.shape[:2] != size:
                if not config.resize_frames:
                    raise InputError(f"{frame.where} is {image.shape[0]}x{image.shape[1]} but the first frame is "
                                     f"{size[0]}x{size[1]} (H x W); frames must have one size (pass "
                                     "--resize-frames to resize them to the first frame's size)")
                image = cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)
            previous = buffer[-1] if buffer else last
            if previous is not None and writer.skip(previous[0]):
                summary.skipped += 1
                flush(reset=True)
            buffer.append((frame.name, image))
            if len(buffer) - (last is None) >= config.batch_size:
                flush()
        flush()
    return summary


# ------------------------------------------------------------------------------------------- demo

def demo_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The bundled real pair (Middlebury Motorcycle, left -> right view, 216x320; see assets/README.md).

    Returns:
        ``(img0, img1, flow, valid)``: uint8 ``[H, W, 3]`` RGB frames, ground-truth flow float32
        ``[H, W, 2]`` and its valid mask bool ``[H, W]``.
    """
    assets = resources.files("neuflow") / "assets"
    img0 = read_image(Path(str(assets / "motorcycle_left.png")))
    img1 = read_image(Path(str(assets / "motorcycle_right.png")))
    flow, valid = read_flow(Path(str(assets / "motorcycle_flow.png")))
    return img0, img1, flow, valid


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` wrote: the picture, the EPE against the bundled ground truth, and a
    notice (non-empty when the weights are untrained)."""

    path: Path
    epe: float | None
    notice: str


def run_demo(output: str | os.PathLike = "demo.png", *, weights: str | os.PathLike | None = None,
             device: str | None = None) -> DemoResult:
    """Run the model on the bundled pair and write one labelled picture (see :func:`neuflow.viz.demo_figure`).

    Args:
        output: picture to write (PNG or JPEG).
        weights: checkpoint; None = the bundled default weights, or, while this install has none,
            a randomly initialised network (the result says so in ``notice``).
        device: where to run (default: cuda if available).
    """
    output = Path(output)
    if output.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"the demo picture must be a .png or .jpg file, got {output}")
    dev = resolve_device(device)
    notice = ""
    if weights is None and checkpoint.default_weights_path() is None:
        torch.manual_seed(0)
        model = NeuFlow().to(dev).eval()
        notice = ("this install has no trained default weights yet (neuflow/weights/neuflow_synthetic_v1.pt); "
                  "the demo ran an UNTRAINED, randomly initialised network, so its flow is meaningless. "
                  "Pass --weights CHECKPOINT to use trained weights.")
    else:
        model = checkpoint.load_model(weights, device=dev)
    img0, img1, gt, valid = demo_pair()
    flow = estimate_flow(img0, img1, model=model)
    epe = flow_metrics(flow.transpose(2, 0, 1), gt.transpose(2, 0, 1), valid)["epe"]
    gt_shown = np.where(valid[..., None], gt, np.nan)
    title = f"NeuFlow v1 on Middlebury Motorcycle (left -> right view), EPE {epe:.2f} px"
    if notice:
        title += "  [UNTRAINED WEIGHTS]"
    write_image(output, demo_figure(img0, img1, flow, gt_flow=gt_shown, title=title))
    return DemoResult(output, float(epe), notice)
