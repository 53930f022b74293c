"""Workflows that chain the packages end to end: the demo, the paper's experiment, the shipped models and the
stage records that let each resume (keys of their configs and inputs). The CLI calls them; so can anyone."""
