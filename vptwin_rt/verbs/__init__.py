"""CLI verb definitions: thin shells over library calls, one module per area."""
