"""Crowd navigation with pose-aware prediction (paper §IV-K); see docs/navigation.md.

Modules: ``crowd`` (recorded crowds), ``forces`` (the social-force navigator), ``simulation``
(trials and the lockstep simulation), ``metrics`` (CrowdNav metrics and the table), ``animation``
(GIFs), ``command`` (``socialpose navigate``). This package imports nothing heavy itself, so the
CLI can register ``navigate`` without loading numpy or torch.
"""
