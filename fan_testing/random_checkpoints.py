"""Checkpoints with random weights, written exactly as save_pretrained writes real ones.

`size="real"` gives the paper's architectures (DINO ViT-S/8, DINOv2 ViT-S/14, CLIP
ViT-B/32, SAM ViT-B) for benchmarks whose timings mean something without the weights;
`size="tiny"` gives few-layer, narrow models for fast tests. Either way the result goes
through the real loading code (fan_core.perception.checkpoints). The CLIP tokenizer is
a byte-level BPE with no merges (every byte one token): real enough to run the text
tower, useless for meaning.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

Kind = Literal["dino", "dinov2", "clip", "sam"]
Size = Literal["tiny", "real"]
KINDS: tuple[Kind, ...] = ("dino", "dinov2", "clip", "sam")


def write_random_checkpoint(kind: Kind, path: Path, size: Size = "tiny", seed: int = 0) -> Path:
    """Write config.json + model.safetensors (+ tokenizer for CLIP) of a random `kind`
    model into `path` and return it."""
    import torch

    torch.manual_seed(seed)
    path.mkdir(parents=True, exist_ok=True)
    from fan_core.perception.checkpoints import quiet_transformers

    with quiet_transformers():
        model = _build(kind, size)
        model.save_pretrained(str(path), safe_serialization=True)
    if kind == "clip":
        write_byte_tokenizer(path)
    return path


def _build(kind: Kind, size: Size) -> Any:
    from transformers import (
        CLIPConfig,
        CLIPModel,
        Dinov2Config,
        Dinov2Model,
        SamConfig,
        SamModel,
        ViTConfig,
        ViTModel,
    )

    tiny = size == "tiny"
    if kind == "dino":
        cfg = ViTConfig(**(_TINY_VIT if tiny else _VIT_S8))
        return ViTModel(cfg, add_pooling_layer=False)
    if kind == "dinov2":
        return Dinov2Model(Dinov2Config(**(_TINY_DINOV2 if tiny else _DINOV2_S14)))
    if kind == "clip":
        text, vision, proj = (_TINY_CLIP if tiny else _CLIP_B32)
        return CLIPModel(CLIPConfig(text_config=text, vision_config=vision, projection_dim=proj))
    if kind == "sam":
        vision, prompt, decoder = (_TINY_SAM if tiny else _SAM_B)
        return SamModel(SamConfig(vision_config=vision, prompt_encoder_config=prompt,
                                  mask_decoder_config=decoder))
    raise ValueError(f"unknown checkpoint kind {kind!r}; use one of {KINDS}")


def _bytes_to_unicode() -> list[str]:
    """GPT-2 / CLIP byte-level alphabet: one printable character per byte."""
    printable = (list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
                 + list(range(ord("®"), ord("ÿ") + 1)))
    chars, extra = printable[:], 0
    for b in range(256):
        if b not in printable:
            printable.append(b)
            chars.append(256 + extra)
            extra += 1
    return [chr(c) for c in chars]


def write_byte_tokenizer(path: Path) -> None:
    """A CLIP tokenizer of 514 tokens (bytes, bytes at word end, start, end) into `path`."""
    from transformers import CLIPTokenizer

    alphabet = _bytes_to_unicode()
    vocab = {c: i for i, c in enumerate(alphabet)}
    vocab.update({c + "</w>": len(alphabet) + i for i, c in enumerate(alphabet)})
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    raw = path / "_bpe"
    raw.mkdir(exist_ok=True)
    (raw / "vocab.json").write_text(json.dumps(vocab))
    (raw / "merges.txt").write_text("#version: 0.2\n")
    CLIPTokenizer.from_pretrained(str(raw)).save_pretrained(str(path))
    for f in raw.iterdir():
        f.unlink()
    raw.rmdir()


_ClipCfg = tuple[dict[str, Any], dict[str, Any], int]  # text, vision, projection dim
_SamCfg = tuple[dict[str, Any], dict[str, Any], dict[str, Any]]  # vision, prompt, decoder
_BOS, _EOS = 512, 513  # ids in the byte tokenizer

_VIT_S8: dict[str, Any] = dict(
    hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536,
    patch_size=8, image_size=224, qkv_bias=True, layer_norm_eps=1e-6)
_TINY_VIT: dict[str, Any] = dict(
    hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
    patch_size=8, image_size=32, layer_norm_eps=1e-6)
_DINOV2_S14: dict[str, Any] = dict(
    hidden_size=384, num_hidden_layers=12, num_attention_heads=6, mlp_ratio=4, patch_size=14,
    image_size=518, layerscale_value=1.0)
_TINY_DINOV2: dict[str, Any] = dict(
    hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_ratio=2, patch_size=14,
    image_size=56)
_CLIP_B32: _ClipCfg = (
    dict(hidden_size=512, intermediate_size=2048, num_hidden_layers=12, num_attention_heads=8,
         max_position_embeddings=77, vocab_size=49408, bos_token_id=_BOS, eos_token_id=_EOS,
         pad_token_id=_EOS),
    dict(hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
         image_size=224, patch_size=32),
    512,
)
_TINY_CLIP: _ClipCfg = (
    dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
         max_position_embeddings=32, vocab_size=514, bos_token_id=_BOS, eos_token_id=_EOS,
         pad_token_id=_EOS),
    dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
         image_size=64, patch_size=16),
    16,
)
_SAM_B: _SamCfg = (
    dict(hidden_size=768, num_hidden_layers=12, num_attention_heads=12, image_size=1024,
         patch_size=16, window_size=14, global_attn_indexes=[2, 5, 8, 11], output_channels=256),
    dict(hidden_size=256, image_size=1024, patch_size=16),
    dict(hidden_size=256),
)
_TINY_SAM: _SamCfg = (
    dict(hidden_size=32, output_channels=32, num_hidden_layers=2, num_attention_heads=2,
         image_size=128, patch_size=16, window_size=4, global_attn_indexes=[1], num_pos_feats=16,
         mlp_dim=64),
    dict(hidden_size=32, image_size=128, patch_size=16, mask_input_channels=4),
    dict(hidden_size=32, mlp_dim=64, num_hidden_layers=2, num_attention_heads=2,
         iou_head_hidden_dim=32),
)
