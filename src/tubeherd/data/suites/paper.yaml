# The paper's experiments as a suite (Figs. 8 and 9, Table I's layouts): the scenarios
# shipped with tubeherd, so that the benchmark and `tubeherd reproduce` share one runner.
schema_version: 1
name: paper
description: the paper's ten scenarios
scenarios:
  - paper/fig8a
  - paper/fig8b
  - paper/fig8c
  - paper/fig9a
  - paper/fig9b
  - paper/fig9c
  - paper/fig9d
  - paper/table1_2x4
  - paper/table1_1x4
  - paper/table1_1x2
time_limit: 300
