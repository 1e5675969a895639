"""The Ego²-Map pre-training set (paper Appendix A): viewpoints, views, paths, semantic maps, shards."""

GENERATOR_VERSION = "2"
