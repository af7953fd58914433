"""Reports of the model-side analyses for people: Markdown, figures, JSON."""
