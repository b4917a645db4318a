#!/usr/bin/env python3
"""Regenerates learner/tests/fixtures/qwen2_tiny.*: a tiny random Qwen2 (Hugging Face
`transformers`), its safetensors weights and its logits for a fixed input, which the
learner's parity test matches to 1e-4.

Requirements: python3 with torch (CPU is enough), transformers, safetensors, numpy.
For example:
    pip install --target /tmp/pydeps transformers safetensors numpy typing_extensions \
        sympy networkx jinja2 fsspec filelock
    PYTHONPATH=/tmp/pydeps:.libtorch python3 scripts/make_qwen2_fixture.py
(`.libtorch` is the torch that scripts/setup installs; any torch 2.x works.)
"""
import json
import os
import sys

import torch
from safetensors.torch import save_file
from transformers import Qwen2Config, Qwen2ForCausalLM

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "learner", "tests", "fixtures")


def main() -> int:
    torch.manual_seed(0)
    cfg = Qwen2Config(
        vocab_size=256,
        hidden_size=64,
        intermediate_size=128,
        num_hidden_layers=2,
        num_attention_heads=4,
        num_key_value_heads=2,
        max_position_embeddings=128,
        rope_theta=10000.0,
        rms_norm_eps=1e-6,
        tie_word_embeddings=True,
        attn_implementation="eager",
    )
    print("rope:", getattr(cfg, "rope_parameters", None) or getattr(cfg, "rope_theta", None))
    model = Qwen2ForCausalLM(cfg).eval()
    # Non-trivial norms and biases so the test exercises them.
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name or name.endswith("bias"):
                p.add_(0.1 * torch.randn_like(p))
    ids = torch.tensor([[1, 17, 42, 99, 3, 250, 128, 7, 64, 33, 200, 5]], dtype=torch.long)
    with torch.no_grad():
        logits = model(input_ids=ids).logits[0]
    os.makedirs(OUT, exist_ok=True)
    state = {k: v.contiguous() for k, v in model.state_dict().items() if k != "lm_head.weight"}
    save_file(state, os.path.join(OUT, "qwen2_tiny.safetensors"))
    save_file({"input_ids": ids[0].contiguous(), "logits": logits.contiguous()},
              os.path.join(OUT, "qwen2_tiny_reference.safetensors"))
    # Written from the values above: newer transformers move rope_theta into
    # rope_parameters, so cfg.to_dict() is not stable across versions.
    fixture_cfg = {
        "vocab_size": 256, "hidden_size": 64, "intermediate_size": 128,
        "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2,
        "rope_theta": 10000.0, "rms_norm_eps": 1e-6, "tie_word_embeddings": True,
        "max_position_embeddings": 128,
    }
    with open(os.path.join(OUT, "qwen2_tiny_config.json"), "w") as f:
        json.dump(fixture_cfg, f, indent=2)
    print("wrote", OUT, "logits", tuple(logits.shape))
    return 0


if __name__ == "__main__":
    sys.exit(main())
