"""What leaves the server for people not in the room: a run as a video (MP4 or GIF), as a
standalone 3D replay file, and as a one-page summary.

The pieces, one job a module: :mod:`web.share.source` (the runs drawn, read through the run
service or from a data directory, and the checks of a request's options),
:mod:`web.share.frames` (a frame drawn with matplotlib), :mod:`web.share.video` (frames
encoded with PyAV), :mod:`web.share.replay_html` (viser's scene serializer),
:mod:`web.share.report` (the summary page), :mod:`web.share.api` (the REST endpoints, a
render pool, its limit and its cache on disk).

They live in ``web/`` because they draw what the dashboard draws, with its colours, names
and words (:mod:`web.geometry`, :mod:`web.wording`, :mod:`web.sentences`, :mod:`web.scene`,
:mod:`web.plots`): the service (``server/``) may not import them. The endpoints are an
extension of the service's app (:class:`web.share.api.Sharing`), mounted by the composition
root with or without the dashboard.
"""
