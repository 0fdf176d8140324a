#!/usr/bin/env python3
"""replace-section.py FILE NAME NEW: puts the text of file NEW between the markers
<!-- NAME:BEGIN --> and <!-- NAME:END --> of FILE (appending the section if FILE has none)."""
import re
import sys

path, name, new_path = sys.argv[1:4]
new = open(new_path).read()
text = open(path).read()
begin, end = f"<!-- {name}:BEGIN -->", f"<!-- {name}:END -->"
block = f"{begin}\n{new}\n{end}"
if begin in text:
    text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, text, flags=re.S)
else:
    text = text + "\n" + block + "\n"
open(path, "w").write(text)
