"""Evaluation of the techniques against labelled clips, and the report (JSON and HTML)."""
