# Every piece of the fast path that measured faster on 2 CPU cores (docs/performance.md). bf16 autocast keeps the
# losses, logits and TD weights in fp32.
trainer:
  precision: bf16-mixed
perf:
  share_encodings: true
  bf16_images: true
  channels_last: false
  compile: false
  bf16_fallback: true  # where bf16 would be emulated (no AVX512 / AMX, a GPU before Ampere), train in fp32
  adam: fused
