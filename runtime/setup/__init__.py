"""Before a run: scenario files, τ and the World computed or loaded, and their on-disk cache."""
