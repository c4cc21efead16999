"""The easy rigid validation split and the held-out part of the photograph library."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from helpers import warp_back
from neuflow.data.rigid import RigidPairs, rigid_pairs
from neuflow.data.synthetic.images import library_split, list_images
from neuflow.errors import InputError, MissingFileError


@pytest.fixture
def library(tmp_path):
    """A folder of 12 'photographs' (smooth random colour fields with detail), some of them held out."""
    rng = np.random.default_rng(0)
    for i in range(12):
        small = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
        img = cv2.resize(small, (640, 480), interpolation=cv2.INTER_CUBIC)
        detail = cv2.GaussianBlur(rng.integers(0, 60, img.shape, dtype=np.uint8), (0, 0), 2.0)
        img = cv2.add(img, detail)  # texture a few pixels wide
        cv2.imwrite(str(tmp_path / f"p{i}.png"), img)
    return tmp_path


def test_held_out_photographs_never_texture_training(library):
    files = list_images(str(library))
    train, held = library_split(files, "train"), library_split(files, "val")
    assert held and train and not set(train) & set(held) and set(train) | set(held) == set(files)
    # the split follows the file name only: the same names elsewhere split the same way
    assert [f.rsplit("/", 1)[1] for f in held] == [f.rsplit("/", 1)[1] for f in
                                                    library_split(tuple("/x/" + f.rsplit("/", 1)[1] for f in files), "val")]
    from neuflow.data.synthetic.images import image_sources

    assert set(image_sources(str(library), False)) == set(train)


def test_rigid_pairs_have_exact_small_homography_flow(library):
    pairs = rigid_pairs(6, size=(96, 128), image_folder=library)
    for img0, img1, flow in pairs:
        assert img0.shape == img1.shape == (96, 128, 3) and img0.dtype == np.uint8 and flow.shape == (96, 128, 2)
        assert np.hypot(flow[..., 0], flow[..., 1]).max() < 20 + 0.1 * 80  # shift, rotation and zoom bounds
        x, y = np.meshgrid(np.arange(128), np.arange(96))
        inside = ((x + flow[..., 0] > 1) & (x + flow[..., 0] < 126) & (y + flow[..., 1] > 1)
                  & (y + flow[..., 1] < 94))  # where frame 0's pixel is seen in frame 1
        diff = np.abs(warp_back(img1, flow) - img0.astype(np.float32))[inside]
        assert inside.mean() > 0.5 and diff.mean() < 2.0, diff.mean()  # frame 1 moved back by the flow is frame 0
        wrong = np.abs(warp_back(img1, flow + 1.0) - img0.astype(np.float32))[inside]
        assert wrong.mean() > 2 * diff.mean()  # and 1 px off is clearly worse: the flow is sub-pixel right
    again = rigid_pairs(6, size=(96, 128), image_folder=library)
    assert all(np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2]) for a, b in zip(pairs, again))
    other = rigid_pairs(1, size=(96, 128), image_folder=library, seed=1)[0]
    assert not np.array_equal(other[2], pairs[0][2])


def test_rigid_dataset_serves_tensors(library):
    ds = RigidPairs(2, size=(64, 96), image_folder=library)
    img0, img1, flow, valid = ds[1]
    assert len(ds) == 2 and img0.shape == (3, 64, 96) and flow.shape == (2, 64, 96) and bool(valid.all())


def test_rigid_errors(tmp_path, library):
    with pytest.raises(InputError, match=r"count must be an integer >= 1, got 0"):
        rigid_pairs(0, image_folder=library)
    with pytest.raises(InputError, match=r"size must be \(height, width\) integers >= 32, got \(16, 96\)"):
        rigid_pairs(1, size=(16, 96), image_folder=library)
    with pytest.raises(InputError, match=r"max_shift must be in \[0, 100\.0\], got -1"):
        rigid_pairs(1, image_folder=library, max_shift=-1)
    with pytest.raises(MissingFileError, match=r"does not exist .*training/textures/get\.sh"):
        rigid_pairs(1, image_folder=tmp_path / "nope")
