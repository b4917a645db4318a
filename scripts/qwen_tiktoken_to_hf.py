#!/usr/bin/env python3
"""Converts Qwen's tiktoken BPE ranks (`qwen.tiktoken`) into a Hugging Face
`tokenizer.json` that reproduces Qwen2's tokenizer. Standard library only.

Id ranges in the output:
  0 .. 151642      the 151,643 byte-level BPE ranks of qwen.tiktoken (rank == id)
  151643           <|endoftext|>  (Qwen2's pad/eos; first id after the ranks)
  151644           <|im_start|>   (chat turn start)
  151645           <|im_end|>     (chat turn end)
Qwen2 (and LLaVA-OneVision's Qwen2-0.5B) stops there: 151,646 tokens, as the
Ask-to-Act paper states. Embedding matrices are padded to 151,936 rows; the extra
rows have no token.
"""

import argparse
import base64
import json
import sys

# Qwen2's pre-tokenizer split; the same pattern as qwen.tiktoken's PAT_STR.
SPLIT_PATTERN = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}"
    r"| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"
)
FIRST_SPECIAL_ID = 151643
SPECIALS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>"]


def byte_symbols():
    """Byte -> printable unicode symbol, the byte-level BPE alphabet: printable
    Latin-1 bytes stand for themselves, the rest move to code points from 256 up."""
    printable = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("¡"), ord("¬") + 1))
        + list(range(ord("®"), ord("ÿ") + 1))
    )
    table = {}
    shifted = 0
    for b in range(256):
        if b in printable:
            table[b] = chr(b)
        else:
            table[b] = chr(256 + shifted)
            shifted += 1
    return table


def load_ranks(path):
    ranks = {}
    with open(path, "rb") as f:
        for line_no, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                token_b64, rank = line.split()
                ranks[base64.b64decode(token_b64)] = int(rank)
            except ValueError as e:
                sys.exit(f"{path}:{line_no}: not a 'base64 rank' line ({e})")
    ids = sorted(ranks.values())
    if ids != list(range(len(ids))):
        sys.exit(f"{path}: ranks are not the contiguous range 0..{len(ids) - 1}")
    return ranks


def build_merges(ranks):
    """A merge (left, right) exists for every way a token splits into two tokens.
    BPE applies the merge whose result has the lowest rank first, as tiktoken does;
    ties between splits of one token go to the split with lower-ranked parts."""
    merges = []
    for token, rank in ranks.items():
        if len(token) < 2:
            continue
        splits = []
        for cut in range(1, len(token)):
            left, right = token[:cut], token[cut:]
            if left in ranks and right in ranks:
                splits.append((ranks[left], ranks[right], left, right))
        splits.sort()
        merges.extend((rank, l_rank, r_rank, left, right) for l_rank, r_rank, left, right in splits)
    merges.sort()
    return [(left, right) for _, _, _, left, right in merges]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tiktoken", help="path to qwen.tiktoken")
    ap.add_argument("out", help="path of the tokenizer.json to write")
    args = ap.parse_args()

    ranks = load_ranks(args.tiktoken)
    if len(ranks) != FIRST_SPECIAL_ID:
        sys.exit(f"{args.tiktoken}: {len(ranks)} ranks, Qwen2 has {FIRST_SPECIAL_ID}")
    symbols = byte_symbols()

    def show(token_bytes):
        return "".join(symbols[b] for b in token_bytes)

    vocab = {show(tok): rank for tok, rank in ranks.items()}
    merges = [[show(l), show(r)] for l, r in build_merges(ranks)]
    byte_level = {"type": "ByteLevel", "add_prefix_space": False, "trim_offsets": False, "use_regex": False}
    doc = {
        "version": "1.0",
        "truncation": None,
        "padding": None,
        "added_tokens": [
            {
                "id": FIRST_SPECIAL_ID + i,
                "content": tok,
                "single_word": False,
                "lstrip": False,
                "rstrip": False,
                "normalized": False,
                "special": True,
            }
            for i, tok in enumerate(SPECIALS)
        ],
        "normalizer": {"type": "NFC"},
        "pre_tokenizer": {
            "type": "Sequence",
            "pretokenizers": [
                {"type": "Split", "pattern": {"Regex": SPLIT_PATTERN}, "behavior": "Isolated", "invert": False},
                byte_level,
            ],
        },
        "post_processor": byte_level,
        "decoder": byte_level,
        "model": {
            "type": "BPE",
            "dropout": None,
            "unk_token": None,
            "continuing_subword_prefix": "",
            "end_of_word_suffix": "",
            "fuse_unk": False,
            "byte_fallback": False,
            "ignore_merges": False,
            "vocab": vocab,
            "merges": merges,
        },
    }
    tmp = args.out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, ensure_ascii=False)
    import os

    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
