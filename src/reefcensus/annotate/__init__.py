"""Annotation and review in the browser: one-click points, boxes, verifying detections."""
