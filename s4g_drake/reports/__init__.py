"""Evaluation and reports: Table 1 on held-out scenes, the paper's tables, training curves, Fig. 4,
label coverage and label views."""
