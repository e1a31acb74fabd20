"""A model + G-code pair, compared: the model aligned to the toolpaths (translation, quarter turns
about z, uniform scale, copies), then each copy's footprint, components and holes layer by layer
(docs/pairs.md). `cross_check` is the entry; the judge calls it and the rule ``same_model`` reads it."""

from gatekeeper.crosscheck.check import cross_check

__all__ = ["cross_check"]
