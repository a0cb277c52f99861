"""The MPC machinery every stage shares: the multiple-shooting transcription
(:mod:`.transcription`), the solver back ends (:mod:`.backends`), the task terms as
residuals (:mod:`.terms`), the condensed SQP (:mod:`.sqp`), compiled-code caching
(:mod:`.jit`) and the closed-loop controller with its fallback chain
(:mod:`.controller`)."""
