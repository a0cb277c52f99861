# The standard benchmark: 240 generated scenes, 80 per difficulty class (easy: no
# obstacles; medium: obstacles beside the way; hard: obstacles across the way, narrow
# passages, objects near walls and in corners). The controller was not tuned on them.
schema_version: 1
name: standard
description: 240 generated scenes, 80 per difficulty class
seed: 1
classes: {easy: 80, medium: 80, hard: 80}
time_limit: 300
