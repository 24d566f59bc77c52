"""Learned-model manifest and the cache that holds their weights."""
