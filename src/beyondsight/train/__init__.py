"""Training and prediction: version -> tensors, streaming sampler, two-stage loop, checkpoints."""
