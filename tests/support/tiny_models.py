"""Tiny, randomly initialised models saved as real checkpoints: the learned backends' code paths, offline."""

from __future__ import annotations

from pathlib import Path

from backend.perception.depth_anything import IMAGENET_MEAN, IMAGENET_STD

TINY_MAX_DEPTH_M = 20  # an int, as transformers 5 types DepthAnythingConfig.max_depth


def tiny_depth_anything(folder: Path, depth_type: str = "metric", processor: bool = False) -> Path:
    import torch
    from transformers import AutoModelForDepthEstimation, DepthAnythingConfig, Dinov2Config

    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=4,
        num_attention_heads=2,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,  # Depth Anything reshapes the tokens itself, as the released configs say
    )
    config = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[8, 16, 32, 32],
        fusion_hidden_size=16,
        head_hidden_size=8,
        depth_estimation_type=depth_type,
        max_depth=TINY_MAX_DEPTH_M,
    )
    torch.manual_seed(0)
    model = AutoModelForDepthEstimation.from_config(config)
    with torch.no_grad():  # a fresh head outputs a constant map; give it some texture
        for name, param in model.named_parameters():
            if name.startswith("head."):
                param.normal_(0.0, 0.5)
    model.save_pretrained(folder)
    if processor:
        from transformers import DPTImageProcessor

        DPTImageProcessor(
            size={"height": 518, "width": 518},
            keep_aspect_ratio=True,
            ensure_multiple_of=14,
            resample=3,
            image_mean=list(IMAGENET_MEAN),
            image_std=list(IMAGENET_STD),
        ).save_pretrained(folder)
    return folder
