"""Tiny randomly initialised models saved to disk, loaded through the real code paths."""

from __future__ import annotations


def tiny_segmenter(path, kind="segformer"):
    """A 150-class ADE20K-shaped segmentation model (segformer | upernet | mask2former) at ``path``."""
    import transformers as tf

    id2label = {i: f"c{i}" for i in range(150)}
    if kind == "segformer":
        cfg = tf.SegformerConfig(num_labels=150, id2label=id2label, label2id={v: k for k, v in id2label.items()},
                                 hidden_sizes=[8, 16, 24, 32], depths=[1, 1, 1, 1], num_attention_heads=[1, 1, 1, 1],
                                 decoder_hidden_size=16)
        model = tf.SegformerForSemanticSegmentation(cfg)
    elif kind == "mask2former":
        backbone = tf.SwinConfig(embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4,
                                 out_features=["stage1", "stage2", "stage3", "stage4"])
        cfg = tf.Mask2FormerConfig(backbone_config=backbone, num_labels=150, id2label=id2label,
                                   label2id={v: k for k, v in id2label.items()}, hidden_dim=32, feature_size=32,
                                   mask_feature_size=32, num_queries=8, encoder_layers=1, decoder_layers=2,
                                   num_attention_heads=2, encoder_feedforward_dim=32, dim_feedforward=32)
        tf.Mask2FormerForUniversalSegmentation(cfg).save_pretrained(path)
        tf.Mask2FormerImageProcessor(size={"height": 64, "width": 64}).save_pretrained(path)
        return path
    else:
        backbone = tf.SwinConfig(embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4,
                                 out_features=["stage1", "stage2", "stage3", "stage4"])
        cfg = tf.UperNetConfig(backbone_config=backbone, num_labels=150, id2label=id2label,
                               label2id={v: k for k, v in id2label.items()}, hidden_size=16,
                               auxiliary_in_channels=32, use_auxiliary_head=False)
        model = tf.UperNetForSemanticSegmentation(cfg)
    model.save_pretrained(path)
    tf.SegformerImageProcessor(size={"height": 64, "width": 64}).save_pretrained(path)
    return path


def rgb_world(root):
    """One small synthetic scan (48 x 40 images, 8 episodes) at ``root / "mp"`` and a random
    ResNet-18 checkpoint at ``root / "r18.pth"``: what the RGB pipeline's tests run on."""
    import torch

    from vln3d.data.synthetic.generate import SynthParams, generate
    from vln3d.models.resnet import ResNet

    generate(root / "mp", SynthParams(scans=1, width=48, height=40, episodes_per_scan=8), progress=False)
    torch.manual_seed(0)
    torch.save(ResNet("resnet18").state_dict(), root / "r18.pth")
    return root / "mp", root / "r18.pth"
