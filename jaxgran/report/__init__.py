"""Figures of run and scan folders (`figures`) and pictures of packings (`packing_picture`)."""
