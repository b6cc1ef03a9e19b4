"""Self-contained HTML and Markdown reports."""
