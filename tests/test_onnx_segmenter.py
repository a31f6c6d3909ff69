"""The ONNX YOLO-seg backend on small models built here with the onnx helper API (nothing downloaded).

The test models compute their prototypes from the input image (a fixed strided convolution: channel
0 is ``2·mean(R) − 1`` over each 4×4 block, the rest zero), so a detection whose first coefficient
is positive gets exactly the bright-red region of the letterboxed input as its mask; ``output0`` is a
constant in the raw ``(1, 4+nc+32, N)`` or the end-to-end ``(1, K, 38)`` layout.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("onnxruntime") is None or importlib.util.find_spec("onnx") is None,
    reason="onnx extra not installed",
)

from rog_cell.cell.config import SegmenterConfig  # noqa: E402
from rog_cell.cell.errors import ConfigError  # noqa: E402
from rog_cell.cell.perception.onnx_segmenter import (  # noqa: E402
    OnnxSegmenter,
    letterbox,
    nms,
    parse_class_names,
)
from rog_cell.cell.perception.segmentation import make_segmenter  # noqa: E402
from rog_cell.cell.perception.segmenter_inputs import WeightsError  # noqa: E402
from rog_cell.cell.rgbd import FrameError  # noqa: E402

S = 320
NM = 32
NAMES = {0: "tomato_body", 1: "onion_body", 2: "root"}
W0, H0 = 848, 480
RATIO = S / W0  # 848 is the longer side
PAD_Y = round((S - round(H0 * RATIO)) / 2 - 0.1)


def _build_model(path: Path, out0: np.ndarray, *, names: dict[int, str] | None = None) -> Path:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    weight = np.zeros((NM, 3, 4, 4), np.float32)
    weight[0, 0] = 2.0 / 16.0
    bias = np.zeros(NM, np.float32)
    bias[0] = -1.0
    nodes = [
        helper.make_node("Conv", ["images", "w", "b"], ["output1"], kernel_shape=[4, 4], strides=[4, 4]),
        helper.make_node("Constant", [], ["output0"], value=numpy_helper.from_array(out0.astype(np.float32))),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_yolo_seg",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, S, S])],
        [
            helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out0.shape)),
            helper.make_tensor_value_info("output1", TensorProto.FLOAT, [1, NM, S // 4, S // 4]),
        ],
        initializer=[numpy_helper.from_array(weight, "w"), numpy_helper.from_array(bias, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    if names is not None:
        helper.set_model_props(model, {"names": repr(names), "imgsz": f"[{S}, {S}]"})
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _to_input(box_frame: tuple[float, float, float, float]) -> np.ndarray:
    """A frame box (x1, y1, x2, y2) in letterboxed input pixels."""
    x1, y1, x2, y2 = box_frame
    return np.array([x1 * RATIO, y1 * RATIO + PAD_Y, x2 * RATIO, y2 * RATIO + PAD_Y], np.float32)


def _frame_with_red_box(box: tuple[int, int, int, int]) -> np.ndarray:
    rgb = np.full((H0, W0, 3), 40, np.uint8)
    x1, y1, x2, y2 = box
    rgb[y1:y2, x1:x2, 0] = 250
    return rgb


def _coeff(sign: float) -> np.ndarray:
    c = np.zeros(NM, np.float32)
    c[0] = 10.0 * sign
    return c


# Frame boxes: two red objects (bodies) and the root box inside the first.
BODY_A = (100, 80, 300, 280)
BODY_B = (500, 200, 700, 400)
ROOT_A = (160, 100, 240, 160)


def _raw_out0() -> np.ndarray:
    """Raw layout, nc = 3: two good detections, a duplicate of A (suppressed), a same-box other class
    (kept: NMS is class-aware), and a low-score one (dropped)."""
    rows = []

    def row(box: tuple[float, ...], cls: int, score: float, sign: float = 1.0) -> None:
        x1, y1, x2, y2 = _to_input(box)
        scores = np.zeros(3, np.float32)
        scores[cls] = score
        rows.append(np.concatenate([[(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], scores, _coeff(sign)]))

    row(BODY_A, 0, 0.9)
    row((104, 84, 302, 282), 0, 0.8)  # duplicate of A: IoU > 0.7, lower score
    row(BODY_B, 1, 0.85)
    row(ROOT_A, 2, 0.7)
    row(BODY_A, 2, 0.6, sign=0.0)  # same box as A, class root: kept by class-aware NMS, empty mask
    row((400, 50, 450, 100), 0, 0.2)  # below the threshold
    n = 2100
    out = np.zeros((4 + 3 + NM, n), np.float32)
    out[:, : len(rows)] = np.array(rows, np.float32).T
    return out[None]


def _e2e_out0() -> np.ndarray:
    rows = np.zeros((300, 6 + NM), np.float32)
    for i, (box, cls, score) in enumerate(
        [(BODY_A, 0, 0.95), (BODY_B, 1, 0.9), (ROOT_A, 2, 0.8), (BODY_A, 1, 0.1)]
    ):
        rows[i, :4] = _to_input(box)
        rows[i, 4] = score
        rows[i, 5] = cls
        rows[i, 6:] = _coeff(1.0)
    return rows[None]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.logical_and(a, b).sum() / max(np.logical_or(a, b).sum(), 1))


def _box_mask(box: tuple[int, int, int, int]) -> np.ndarray:
    m = np.zeros((H0, W0), bool)
    m[box[1] : box[3], box[0] : box[2]] = True
    return m


def test_letterbox_geometry() -> None:
    rgb = np.zeros((H0, W0, 3), np.uint8)
    x, lb = letterbox(rgb, S)
    assert x.shape == (1, 3, S, S) and x.dtype == np.float32
    assert lb.new_w == S and lb.new_h == round(H0 * RATIO) and lb.pad_x == 0 and lb.pad_y == PAD_Y
    assert np.allclose(x[0, :, : lb.pad_y - 1], 114 / 255)  # padding rows
    assert np.allclose(x[0, :, lb.pad_y + 1 : lb.pad_y + lb.new_h - 1], 0.0)  # the image


def test_nms_keeps_best_of_overlapping() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], np.float32)
    keep = nms(boxes, np.array([0.5, 0.9, 0.8], np.float32), 0.5)
    assert keep.tolist() == [1, 2]


@pytest.mark.parametrize("layout", ["raw", "e2e"])
def test_decodes_boxes_masks_and_classes(tmp_path: Path, layout: str) -> None:
    out0 = _raw_out0() if layout == "raw" else _e2e_out0()
    seg = OnnxSegmenter.load(_build_model(tmp_path / "m.onnx", out0), class_names=NAMES, score_threshold=0.5)
    assert seg.size == S
    rgb = _frame_with_red_box(BODY_A)
    rgb[BODY_B[1] : BODY_B[3], BODY_B[0] : BODY_B[2], 0] = 250

    dets = seg.detect(rgb)
    expected = [(0, BODY_A), (1, BODY_B), (2, ROOT_A)] + ([(2, BODY_A)] if layout == "raw" else [])
    got = sorted((d.class_id, tuple(np.round(d.box_xyxy).astype(int))) for d in dets)
    assert got == sorted(expected), got  # duplicate suppressed, low score dropped, boxes un-letterboxed

    by_class = {(d.class_id, tuple(np.round(d.box_xyxy).astype(int))): d for d in dets}
    # Masks follow the red regions, mapped back through the letterbox and clipped to the box.
    assert _iou(by_class[(0, BODY_A)].mask, _box_mask(BODY_A)) > 0.95
    assert _iou(by_class[(1, BODY_B)].mask, _box_mask(BODY_B)) > 0.95
    assert _iou(by_class[(2, ROOT_A)].mask, _box_mask(ROOT_A)) > 0.9
    assert not by_class[(2, ROOT_A)].mask[~_box_mask(ROOT_A)].any()

    instances = seg.segment(rgb, np.zeros((H0, W0), np.float32))
    kinds = sorted((i.cls, i.produce) for i in instances)
    # The raw layout's root-class duplicate of A has zero coefficients: empty mask, dropped.
    assert kinds == [("body", "onion"), ("body", "tomato"), ("root", None)]
    scores = {(i.cls, i.produce): i.score for i in instances}
    assert scores[("body", "tomato")] == pytest.approx(0.9 if layout == "raw" else 0.95)


def test_class_names_from_metadata_and_config(tmp_path: Path) -> None:
    path = _build_model(
        tmp_path / "m.onnx", _e2e_out0(), names={0: "tomato_body", 1: "onion_body", 2: "onion_root"}
    )
    seg = make_segmenter(SegmenterConfig(backend="onnx", weights="m.onnx"), base_dir=str(tmp_path))
    assert isinstance(seg, OnnxSegmenter)
    inst = seg.segment(_frame_with_red_box(ROOT_A), np.zeros((H0, W0), np.float32))
    # Only the root box is red: body A's mask is that region, body B's is empty (dropped).
    assert sorted((i.cls, i.produce) for i in inst) == [("body", "tomato"), ("root", "onion")]

    seg2 = OnnxSegmenter.load(path, class_names={0: "body", 1: "body", 2: "tomato_root"})
    inst2 = seg2.segment(_frame_with_red_box(ROOT_A), np.zeros((H0, W0), np.float32))
    assert sorted((i.cls, str(i.produce)) for i in inst2) == [("body", "None"), ("root", "tomato")]


def test_bad_names_files_and_inputs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not 'body'"):
        parse_class_names({0: "apple"})
    assert parse_class_names({3: "Onion_Root"})[3].produce == "onion"
    with pytest.raises(ConfigError, match="weights"):
        OnnxSegmenter.from_config(SegmenterConfig(backend="onnx"))
    with pytest.raises(WeightsError, match="not found"):
        OnnxSegmenter.load(tmp_path / "missing.onnx", class_names=NAMES)
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(WeightsError, match="cannot load"):
        OnnxSegmenter.load(tmp_path / "junk.onnx", class_names=NAMES)
    no_names = _build_model(tmp_path / "m.onnx", _e2e_out0())
    with pytest.raises(WeightsError, match="no class names"):
        OnnxSegmenter.load(no_names)
    seg = OnnxSegmenter.load(no_names, class_names=NAMES)
    with pytest.raises(FrameError, match="depth_m is"):
        seg.segment(np.zeros((H0, W0, 3), np.uint8), np.zeros((H0, W0 - 1), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        seg.segment(np.zeros((H0, W0, 3), np.float32), np.zeros((H0, W0), np.float32))  # type: ignore[arg-type]
