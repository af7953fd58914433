"""Reports for people: figures and Markdown."""
