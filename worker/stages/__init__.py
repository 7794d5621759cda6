"""The stages of the pipelines, one module each. A stage is a function
``run(ctx: JobContext) -> None`` that reads what earlier stages left in ``ctx.data``,
reports progress through ``ctx.progress`` and adds its own section to ``ctx.metrics``."""
