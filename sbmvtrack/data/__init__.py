"""Data: dataset readers (:mod:`.datasets`), pair sampling (:mod:`.sampler`), crop processing
(:mod:`.processing`), the training loader (:mod:`.loader`), and the generated benchmarks
(:mod:`.synthetic`, :mod:`.photo`)."""
