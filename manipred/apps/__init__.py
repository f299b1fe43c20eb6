"""What users run: the command line, streaming and export, the human study, the annotation page."""
