"""Training utilities shared by the tokenizer and the policy (resumable checkpoints)."""
