"""The stages of the pipelines, one thin module each, grouped by job kind
(`worker.stages.monocular`, `worker.stages.multiview`), plus what the kinds share
(`export`). A stage is ``run(ctx: JobContext, state) -> state``: it reads what earlier
stages left in its kind's typed state, calls the algorithms (`worker.perception`,
`worker.fitting`, `worker.clothing`, ...), reports progress through ``ctx.progress``,
adds its own section to ``ctx.metrics`` and returns the state with its results added."""
