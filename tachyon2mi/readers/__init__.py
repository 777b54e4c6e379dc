"""The statement readers of the scene-file parser (:mod:`tachyon2mi.parser` drives them).

Layout, one responsibility per module:

* :mod:`.cursor` — the position in the token list and the reading of single fields, with
  the errors they raise;
* :mod:`.context` — the shared state of one parse (warning sink, sources, features,
  everything collected) and its assembly into the frozen model;
* handler groups, dispatched from :data:`tachyon2mi.grammar.STATEMENTS`:
  :mod:`.settings` (camera, shader mode, background, fog), :mod:`.lights`,
  :mod:`.textures` (texture bodies and names, images), :mod:`.objects` (primitives read
  one at a time), :mod:`.volumes` (SCALARVOL, SCAPE);
* :mod:`.bulk` — segments of bulk statements that :mod:`tachyon2mi.bulkscan` read from
  the file's bytes, handed to the context as arrays (speed only);
* :mod:`.runs` — the column-wise reading of runs of bulk statements (speed only).

Nothing here knows the renderer.
"""
