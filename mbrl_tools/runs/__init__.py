"""A run directory (`finetune`, `transfer`): its files, lock, fresh start and resume, and metrics.jsonl."""
