"""``python -m sweep.scenes [FILE]``: the scene-file field reference, generated from the schema
(:mod:`sweep.scenes.schema`), to FILE or standard output (docs/scene_reference.md is this)."""
import sys

from .schema import reference_markdown

text = reference_markdown()
if len(sys.argv) > 1:
    with open(sys.argv[1], "w") as f:
        f.write(text)
else:
    sys.stdout.write(text)
