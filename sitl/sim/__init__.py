"""The Monte Carlo simulator of whole missions (``guardian sim``) and its figures, batched and in-process."""
