"""The compiled runtime: programs cached by structure, chains on CPU cores, the
persistent compilation cache, and fits spread over processes."""
