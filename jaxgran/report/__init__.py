"""Figures of run and scan folders (`figures`), pictures of packings (`packing_picture`), and
the worker processes that draw a run's figures while it computes (`figure_workers`)."""
