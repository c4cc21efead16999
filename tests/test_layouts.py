"""Layouts and names users bring from torchvision/ptlflow: HWC arrays and CHW tensors, tensor output,
metric aliases, and ONNX files that take any size."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import neuflow
from neuflow import flow_to_color, read_flow, write_flow
from neuflow.core.errors import InputError
from neuflow.flow.metrics import ALIAS_NAMES, MetricAccumulator, flow_metrics


@pytest.fixture(scope="module")
def flow_hwc():
    rng = np.random.default_rng(0)
    return (rng.normal(size=(6, 7, 2)) * 4).astype(np.float32)


def test_flow_to_color_takes_chw_and_nchw_tensors_and_returns_tensors(flow_hwc):
    expected = flow_to_color(flow_hwc)  # NumPy in, NumPy out: uint8 [H, W, 3]
    assert isinstance(expected, np.ndarray) and expected.shape == (6, 7, 3) and expected.dtype == np.uint8
    chw = torch.from_numpy(flow_hwc).permute(2, 0, 1)
    color = flow_to_color(chw)  # a tensor in, a tensor out (torchvision's flow_to_image): uint8 [3, H, W]
    assert isinstance(color, torch.Tensor) and color.dtype == torch.uint8 and color.shape == (3, 6, 7)
    np.testing.assert_array_equal(color.permute(1, 2, 0).numpy(), expected)
    batch = flow_to_color(torch.stack([chw, 2 * chw]), max_radius=3.0)  # [B, 2, H, W] -> [B, 3, H, W]
    assert batch.shape == (2, 3, 6, 7)
    np.testing.assert_array_equal(batch[0].permute(1, 2, 0).numpy(), flow_to_color(flow_hwc, max_radius=3.0))
    np.testing.assert_array_equal(batch[1].permute(1, 2, 0).numpy(), flow_to_color(2 * flow_hwc, max_radius=3.0))
    per_image = flow_to_color(torch.stack([chw, 2 * chw]))  # max_radius=None: each flow scaled on its own
    np.testing.assert_array_equal(per_image[0], per_image[1])
    with pytest.raises(InputError, match=r"flow tensor must have shape \[2, H, W\] or \[B, 2, H, W\] "
                                         r"\(channel 0 = u, 1 = v\), got \[6, 7, 2\]"):
        flow_to_color(torch.from_numpy(flow_hwc))


@pytest.mark.parametrize("ext", [".flo", ".png", ".npy"])
def test_write_flow_takes_tensors(tmp_path, flow_hwc, ext):
    valid = np.ones(flow_hwc.shape[:2], bool)
    valid[0, 0] = False
    chw = torch.from_numpy(flow_hwc).permute(2, 0, 1).contiguous()
    write_flow(tmp_path / f"a{ext}", chw, torch.from_numpy(valid))
    write_flow(tmp_path / f"b{ext}", flow_hwc, valid)
    (fa, va), (fb, vb) = read_flow(tmp_path / f"a{ext}"), read_flow(tmp_path / f"b{ext}")
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(va, vb)
    write_flow(tmp_path / f"c{ext}", chw[None], torch.from_numpy(valid)[None].float())  # [1, 2, H, W], float mask
    np.testing.assert_array_equal(read_flow(tmp_path / f"c{ext}")[0], fb)
    with pytest.raises(InputError, match=r"valid tensor must have shape \[H, W\] or \[1, H, W\], got \[2, 6, 7\]"):
        write_flow(tmp_path / f"d{ext}", chw, torch.ones(2, 6, 7))


def test_flow_metrics_takes_hwc_arrays_and_chw_tensors(flow_hwc):
    gt = np.zeros_like(flow_hwc)
    ref = flow_metrics(torch.from_numpy(flow_hwc).permute(2, 0, 1), torch.from_numpy(gt).permute(2, 0, 1))
    assert flow_metrics(flow_hwc, gt) == ref  # NumPy [H, W, 2]
    assert flow_metrics(flow_hwc, torch.zeros(2, 6, 7)) == ref  # mixed layouts
    batch = flow_metrics(np.stack([flow_hwc, flow_hwc]), np.stack([gt, gt]))  # [B, H, W, 2]
    assert batch["epe"] == pytest.approx(ref["epe"]) and batch["n_pixels"] == 2 * ref["n_pixels"]
    acc = MetricAccumulator()
    acc.add(flow_hwc, gt, np.ones((6, 7)))
    assert acc.result()["epe"] == pytest.approx(ref["epe"])


def test_metric_aliases_are_fractions_below_the_threshold():
    # EPEs 0, 1 (exactly: not below 1), 2, 4, 6 and a Fl outlier count of 2 (4 and 6 px, gt 0)
    pred = torch.tensor([[[0.0, 1.0, 2.0, 4.0, 6.0]], [[0.0] * 5]])
    m = flow_metrics(pred, torch.zeros_like(pred))
    assert (m["px1"], m["px3"], m["px5"]) == pytest.approx((1 / 5, 3 / 5, 4 / 5))
    assert m["outlier_1px"] == pytest.approx(60.0)  # 2, 4, 6 > 1: the EPE-1 pixel is neither
    assert m["f1"] == m["flall"] == m["fl_all"] == pytest.approx(40.0)
    empty = flow_metrics(pred, torch.zeros_like(pred), torch.zeros(1, 5))
    assert all(np.isnan(empty[k]) for k in ALIAS_NAMES)


def test_eval_json_carries_the_aliases():
    from neuflow.evaluation.evaluate import evaluate

    class Shifted(torch.utils.data.Dataset):
        def __len__(self):
            return 1

        def __getitem__(self, i):
            img = torch.rand(3, 32, 48) * 255
            return img, img, torch.ones(2, 32, 48), torch.ones(32, 48)

    metrics = evaluate(neuflow.models.neuflow_test(), Shifted(), progress=False).to_dict()["metrics"]
    for name in ("epe", "px1", "px3", "px5", "f1", "flall"):
        assert name in metrics
    assert 0.0 <= metrics["px1"] <= metrics["px3"] <= metrics["px5"] <= 1.0


def test_estimate_flow_can_return_a_tensor():
    model = neuflow.models.neuflow_test()
    rng = np.random.default_rng(1)
    img0 = rng.integers(0, 255, (40, 56, 3), dtype=np.uint8)
    img1 = np.roll(img0, 2, axis=1)
    ref = neuflow.estimate_flow(img0, img1, model=model, device="cpu")
    t0, t1 = (torch.from_numpy(i).permute(2, 0, 1) for i in (img0, img1))
    out = neuflow.estimate_flow(t0, t1, model=model, device="cpu", return_tensor=True)
    assert isinstance(out, torch.Tensor) and out.shape == (2, 40, 56) and out.dtype == torch.float32
    assert out.device == t0.device and not out.is_inference()
    np.testing.assert_array_equal(out.permute(1, 2, 0).numpy(), ref)
    batched = neuflow.estimate_flow(t0[None], t1[None], model=model, device="cpu", return_tensor=True, scale=0.8)
    assert batched.shape == (1, 2, 40, 56)
    from_numpy = neuflow.estimate_flow(img0, img1, model=model, device="cpu", return_tensor=True)
    assert from_numpy.shape == (2, 40, 56) and from_numpy.device.type == "cpu"


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_tensor_output_stays_on_cuda(tmp_path):
    model = neuflow.models.neuflow_test().cuda()
    img0 = torch.randint(0, 255, (3, 48, 64), dtype=torch.uint8, device="cuda")
    out = neuflow.estimate_flow(img0, torch.roll(img0, 2, dims=2), model=model, return_tensor=True)
    assert out.device.type == "cuda" and out.shape == (2, 48, 64)
    color = flow_to_color(out)
    assert color.shape == (3, 48, 64) and color.device.type == "cuda"
    write_flow(tmp_path / "f.flo", out)
    np.testing.assert_array_equal(read_flow(tmp_path / "f.flo")[0], out.permute(1, 2, 0).cpu().numpy())
    assert flow_metrics(out, torch.zeros_like(out))["n_pixels"] == 48 * 64


# ----------------------------------------------------------------------------- ONNX: any size, followable hints
@pytest.mark.slow
@pytest.mark.parametrize("padding", ["kitti"])  # "sintel", the default: tests/test_export.py's dynamic export
def test_dynamic_onnx_file_takes_any_size_in_plain_onnxruntime(tmp_path, padding):
    ort = pytest.importorskip("onnxruntime")
    from neuflow.inference.export import export_onnx

    model = neuflow.models.neuflow_test()
    report = export_onnx(model, tmp_path / "d.onnx", height=48, width=64, dynamic=True, padding=padding)
    assert (56, 68) in report.sizes  # the export's own check covers a size that is not a multiple of 16
    session = ort.InferenceSession(str(tmp_path / "d.onnx"), providers=["CPUExecutionProvider"])
    x0 = torch.rand(2, 3, 50, 70) * 255
    x1 = torch.roll(x0, 2, dims=3)
    out = session.run(["flow"], {"img0": x0.numpy(), "img1": x1.numpy()})[0]  # no host padding
    with torch.inference_mode():
        ref = model.eval()(x0, x1, padding=padding)[-1]
    assert out.shape == (2, 2, 50, 70)
    np.testing.assert_allclose(out, ref.numpy(), atol=1e-3)


@pytest.mark.parametrize("size, export, expected", [
    ((1080, 1920), (432, 768), "resize the images with max_side=768 (--max-side 768 on the command line)"),
    ((1080, 1920), (384, 512), "no resize turns 1080x1920 into 384x512 (another aspect ratio): export for their "
                               "aspect ratio (neuflow export onnx --height 288 --width 512) and run with --max-side "
                               "512, or export with --dynamic (any size)"),
    ((216, 384), (432, 768), "resize the images with scale=2 (--scale 2 on the command line)"),
    ((64, 64), (48, 64), "no resize turns 64x64 into 48x64 (another aspect ratio): export for their size "
                         "(neuflow export onnx --height 64 --width 64), or export with --dynamic (any size)"),
])
def test_static_onnx_size_hint_can_be_followed(size, export, expected):
    from neuflow.inference.api import resized_size
    from neuflow.backends.onnx import resize_hint

    hint = resize_hint(size, export)
    assert hint == expected
    if "max_side=" in hint and "no resize" not in hint:
        assert resized_size(*size, max_side=int(hint.split("max_side=")[1].split()[0])) == export
