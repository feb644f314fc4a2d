"""How the Qwen3-VL backend meets a Hugging Face checkpoint: its tokenizer, a tiny config, its image processor.

Tokens. The prompt is built in our vocabulary (``PromptVocab``: specials, one token per number, markers, words) and
mapped token by token onto the checkpoint's tokenizer (``token_map``): numbers, markers and specials must be single
tokens there (``from_base`` adds the missing ones to a base tokenizer and resizes the embeddings); a word becomes
the tokenizer's own pieces of " word". ``build_tokenizer`` makes the offline tokenizer of a model built from a config:
a ``tokenizers`` WordLevel over exactly our vocabulary + Qwen's vision specials, wrapped as a
``PreTrainedTokenizerFast`` and saved with the checkpoint.

Images. Each ``<img>`` slot of the prompt (one per camera of a window, windows in prompt order) becomes
``<|vision_start|> <|image_pad|>×n <|vision_end|>`` with n = the image's patches / merge_size², and the images go
through Qwen3-VL's own image processor class, ``Qwen2VLImageProcessorPil`` (what transformers' auto mapping names
for ``qwen3_vl`` without torchvision), built from parameters that match the vision tower (patch, temporal patch,
merge size; mean/std 0.5 as Qwen3-VL ships), with its pixel bounds set so our already-resized frames
(``PolicyConfig.image_sizes``) are only rounded to a multiple of patch × merge, never upscaled to Qwen's 256² minimum.
``mm_token_type_ids`` (1 at image tokens) lets the model compute its 3-D M-RoPE positions. We do not use
``Qwen3VLProcessor``: it tokenizes chat-template text (our prompt is token ids) and needs a video processor.
"""

from __future__ import annotations

from typing import Mapping

from models.policy.prompt import MARKERS, PromptVocab
from models.text_actions import SPECIAL_TOKENS

VISION_START, VISION_END, IMAGE_PAD, VIDEO_PAD = "<|vision_start|>", "<|vision_end|>", "<|image_pad|>", "<|video_pad|>"
QWEN_SPECIALS = (VISION_START, VISION_END, IMAGE_PAD, VIDEO_PAD)
QWEN_IMAGE_MEAN = QWEN_IMAGE_STD = (0.5, 0.5, 0.5)  # Qwen3-VL's preprocessor_config.json


def require_transformers():
    """The ``transformers`` module, or a clear ImportError saying how to get it."""
    try:
        import transformers
    except ImportError as e:
        raise ImportError("the Qwen3-VL backend needs transformers: pip install -e '.[qwen]' "
                          f"(transformers==5.27.1) ({e})") from None
    return transformers


def build_tokenizer(vocab: PromptVocab):
    """Offline ``PreTrainedTokenizerFast``: WordLevel over ``vocab.tokens`` (same ids) + Qwen's vision specials."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers

    hf = require_transformers()
    ids = {t: i for i, t in enumerate((*vocab.tokens, *QWEN_SPECIALS))}
    tok = Tokenizer(models.WordLevel(vocab=ids, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    tok.decoder = decoders.WordPiece(prefix="##", cleanup=False)  # joins tokens with spaces; no token has "##"
    pad, unk, bos, eos, sep = SPECIAL_TOKENS
    return hf.PreTrainedTokenizerFast(tokenizer_object=tok, pad_token=pad, unk_token=unk, bos_token=bos,
                                      eos_token=eos, sep_token=sep, mask_token="<mask>",
                                      extra_special_tokens={"image_token": IMAGE_PAD, "video_token": VIDEO_PAD,
                                                            "vision_start_token": VISION_START,
                                                            "vision_end_token": VISION_END})


def tiny_config(tokenizer, hidden: int = 64, layers: int = 2, heads: int = 4, kv_heads: int = 2,
                vision_hidden: int = 32, vision_depth: int = 2, patch: int = 8, max_positions: int = 4096,
                intermediate: int | None = None):
    """A tiny random Qwen3-VL architecture (tests, benchmarks) over ``tokenizer``'s vocabulary; no download.

    M-RoPE splits each head's rotary half-dimensions into (temporal, height, width) sections, so ``mrope_section``
    must sum to head_dim / 2 (here head_dim 16 → [4, 2, 2]; Qwen3-VL-4B: 128 → [24, 20, 20])."""
    hf = require_transformers()
    head_dim = hidden // heads
    half = head_dim // 2
    hw = half // 4
    section = [half - 2 * hw, hw, hw]
    tid = tokenizer.convert_tokens_to_ids
    return hf.Qwen3VLConfig(
        text_config=dict(vocab_size=len(tokenizer), hidden_size=hidden, intermediate_size=intermediate or 2 * hidden,
                         num_hidden_layers=layers, num_attention_heads=heads, num_key_value_heads=kv_heads,
                         head_dim=head_dim, max_position_embeddings=max_positions, pad_token_id=tokenizer.pad_token_id,
                         rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": section,
                                          "mrope_interleaved": True}),
        vision_config=dict(depth=vision_depth, hidden_size=vision_hidden, intermediate_size=2 * vision_hidden,
                           num_heads=2, patch_size=patch, spatial_merge_size=2, temporal_patch_size=2,
                           out_hidden_size=hidden, num_position_embeddings=64,
                           deepstack_visual_indexes=[vision_depth - 1]),
        image_token_id=tid(IMAGE_PAD), video_token_id=tid(VIDEO_PAD), vision_start_token_id=tid(VISION_START),
        vision_end_token_id=tid(VISION_END), tie_word_embeddings=True)


def make_image_processor(vision_config, image_sizes: Mapping[str, tuple[int, int]],
                         mean_std: tuple | None = None):
    """Qwen3-VL's image processor (PIL backend) matching ``vision_config``; bounds that keep our frame sizes;
    ``mean_std``: the base checkpoint's pixel normalisation (default Qwen3-VL's 0.5 / 0.5)."""
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    require_transformers()
    mean, std = mean_std or (QWEN_IMAGE_MEAN, QWEN_IMAGE_STD)
    factor = vision_config.patch_size * vision_config.spatial_merge_size
    largest = max(w * h for w, h in image_sizes.values())
    return Qwen2VLImageProcessorPil(patch_size=vision_config.patch_size,
                                    temporal_patch_size=vision_config.temporal_patch_size,
                                    merge_size=vision_config.spatial_merge_size,
                                    size={"shortest_edge": factor * factor, "longest_edge": 4 * largest + factor ** 4},
                                    image_mean=list(mean), image_std=list(std))


def token_map(vocab: PromptVocab, tokenizer, add_missing: bool = False) -> list[list[int]]:
    """Our id → the tokenizer's ids. Numbers, markers and specials must be one token each (``add_missing`` adds
    the absent ones to ``tokenizer``); a word is the tokenizer's pieces of " word" (or its own added token when the
    tokenizer has no pieces for it without ``<unk>``)."""
    unk = tokenizer.unk_token_id
    atomic = [t for t in vocab.tokens if t in SPECIAL_TOKENS or t in MARKERS or t.isdigit()]
    word_tokens = [t for t in vocab.tokens if t not in set(atomic)]

    def single(t):
        i = tokenizer.convert_tokens_to_ids(t)
        return None if i is None or (i == unk and t != tokenizer.unk_token) else i

    def pieces(w):
        ids = tokenizer(" " + w, add_special_tokens=False)["input_ids"]
        return ids if ids and unk not in ids else None

    if add_missing:
        missing = [t for t in atomic if single(t) is None] + [w for w in word_tokens if pieces(w) is None
                                                             and single(w) is None]
        if missing:
            tokenizer.add_tokens(missing, special_tokens=True)
    out = []
    for t in vocab.tokens:
        if t in word_tokens:
            ids = pieces(t) or ([single(t)] if single(t) is not None else None)
        else:
            ids = [single(t)] if single(t) is not None else None
        if ids is None:
            raise ValueError(f"token {t!r} of the policy vocabulary has no single token in the tokenizer")
        out.append(ids)
    return out


__all__ = ["IMAGE_PAD", "QWEN_IMAGE_MEAN", "QWEN_IMAGE_STD", "QWEN_SPECIALS", "VIDEO_PAD", "VISION_END",
           "VISION_START", "build_tokenizer", "make_image_processor", "require_transformers", "tiny_config",
           "token_map"]
