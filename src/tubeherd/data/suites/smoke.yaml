# Ten generated scenes over the three difficulty classes: a quick check (CI, a laptop),
# not a measure of the controller.
schema_version: 1
name: smoke
description: ten generated scenes, for CI and a quick look
seed: 0
classes: {easy: 4, medium: 3, hard: 3}
time_limit: 120
