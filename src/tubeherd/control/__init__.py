"""Control: the cost terms (:mod:`.costs`), the MPC problems (:mod:`.ocp`) of the
enveloping (7) and transport (22) stages, and their closed-loop controllers."""
