"""``manipred annotate ROOT``: a local page to set each clip's touching frame, action and hand boxes, saved into
``manifest.csv``. ``server`` holds the API, ``store`` the files it edits, ``frames`` the JPEG frame cache."""
