"""``manipred annotate ROOT``: a local page to label clips (``server``: the API, ``store``: files, ``frames``)."""
