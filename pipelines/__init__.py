"""LunarNav pipelines: staged end-to-end jobs (map, QA, traverse, demo) and benchmarks."""
