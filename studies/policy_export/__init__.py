"""The learned policy's shipped form: which float type `policy.export_policy` stores the weights in
(float32, bfloat16, float16) and what it costs the logits; README.md gives the answer."""

CONFIGS = ()
