"""The experiments as a library: each is a config dataclass and one function (the CLI is a thin
skin over them): datasets, few-shot runs and the paper's tables, training, evaluation and the
safety benchmark, the demo, and their statistics, reports and provenance."""
