"""A tiny Depth Anything V2 with the real architecture and seeded weights (the ``hf`` extra).

No weights can be downloaded where the tests and benchmarks run, so they build this one: DINOv2 with 4
layers of width 32 and the DPT head, saved with ``save_pretrained`` like a hub checkpoint, for
``HFDepthModel`` and ``export-mde``. Its maps are deterministic functions of the image, not depth.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

PREPROCESSOR = {  # as in depth-anything/Depth-Anything-V2-Small-hf's preprocessor_config.json
    "do_normalize": True,
    "do_pad": False,
    "do_rescale": True,
    "do_resize": True,
    "ensure_multiple_of": 14,
    "image_mean": [0.485, 0.456, 0.406],
    "image_processor_type": "DPTImageProcessor",
    "image_std": [0.229, 0.224, 0.225],
    "keep_aspect_ratio": True,
    "resample": 3,
    "rescale_factor": 1 / 255,
    "size": {"height": 518, "width": 518},
    "size_divisor": None,
}


def build_tiny_depth_anything(folder: Path, *, seed: int = 0, preprocessor: bool = True) -> Path:
    """A 4-layer, 32-wide Depth Anything V2 (relative) with seeded weights, saved as a transformers checkpoint."""
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=518,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
    )
    config = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[16, 32, 32, 32],
        fusion_hidden_size=32,
        head_hidden_size=16,
        depth_estimation_type="relative",
    )
    torch.manual_seed(seed)
    model = DepthAnythingForDepthEstimation(config).eval()
    # transformers' init (std 0.02) gives maps of ~1e-6 with 75 % clipped to 0 by the head's last ReLU,
    # which any comparison would pass; fan-in-scaled weights and a bias of 1 on the last conv give
    # maps of 0..10 with < 1 % zeros, the range of the real model's disparity.
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.dim() > 1:
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(p[0].numel()))
            elif name.endswith("bias"):
                p.zero_()
        model.head.conv3.bias.fill_(1.0)
    model.save_pretrained(folder)
    if preprocessor:
        (folder / "preprocessor_config.json").write_text(json.dumps(PREPROCESSOR, indent=2))
    return folder
