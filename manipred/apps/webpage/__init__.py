"""Local pages served from a folder of plain files on 127.0.0.1 (the human study, the annotation page)."""
