"""``manipred annotate ROOT``: a local page to label a dataset's clips frame by frame.

Scrub through each clip, set the touching frame and the action, fix the hand box on any frame, and save into
``manifest.csv`` (atomically; every other column and row kept). The page resumes where you stopped and lists
the clips still missing labels. ``server`` holds the API, ``store`` the files it reads and writes, ``frames``
the JPEG frame cache under ``ROOT/.annotate/``; the HTTP server is the one the human-study page uses.
"""
