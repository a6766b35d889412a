# The authors' setting: fp32, plain eager PyTorch, every forward pass of its own.
trainer:
  precision: 32-true
perf:
  share_encodings: false
  bf16_images: false
  channels_last: false
  compile: false
  bf16_fallback: false
  adam: default
