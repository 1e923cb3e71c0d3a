"""Reference models of the seeds (a later issue): one file per model family, a registry, builders,
losses, channel pruning and one trainer. Empty in this version."""
