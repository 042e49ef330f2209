"""mapper — the conformal map τ: S → Ξ of a surface with holes onto a disk with round holes.

Imports nothing of the rest of the project (DESIGN.md §1).
"""
