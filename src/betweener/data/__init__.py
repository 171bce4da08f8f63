"""Training data: preparing a dataset into a cache, the cache, and windows cut from it."""
