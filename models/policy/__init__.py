"""The text-action policy: a small VLM that writes action chunks as text, conditioned on retrieved micro-demos.

``configuration_policy`` (PolicyConfig), ``modeling_vision`` (image tower), ``modeling_transformer`` (decoder +
KV cache), ``modeling_policy`` (the two together), ``prompt`` (vocabulary and prompt layout), ``masking`` (Target
Action Masking), ``decoding`` (constrained greedy decoding + confidence), ``checkpoint`` (safetensors + provenance),
``data`` / ``contexts`` / ``batching`` (training windows, context providers, batches), ``policy``
(``TextActionPolicy``: reset/infer), ``train`` (``icivla policy train``); ``configuration_qwen`` (QwenBackendConfig)
and ``qwen_backend`` (``QwenTextActionPolicy``: the same contract over HF ``Qwen3VLForConditionalGeneration``, from a
local checkpoint; needs the ``qwen`` extra).

Imports are lazy: ``import models.policy`` does not import torch; only ``qwen_backend`` (and its ``qwen_tokens``,
``qwen_decoding``) imports transformers.
"""
