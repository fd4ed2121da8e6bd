"""``python -m sweep.scenes [FILE]``: the scene-file field reference, generated from the schema
(:mod:`sweep.scenes.schema`), to FILE or standard output (docs/scene_reference.md is this)."""
import sys

from sweep import write_reference

from .schema import reference_markdown

write_reference(reference_markdown(), sys.argv)
