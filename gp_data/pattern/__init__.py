"""Sewing patterns: GarmentCode specification parsing, exact edge curves, and recovery of patterns from particles."""
