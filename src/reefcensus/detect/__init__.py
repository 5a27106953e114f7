"""Detection: RetinaNet training, fine-tuning and inference (issue: detection)."""
