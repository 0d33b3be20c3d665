"""``harpy pack``: real drone video and flight logs into a Harpy log.

- :mod:`harpy.pack.srt` — DJI SRT subtitles (every known variant) into telemetry samples.
"""
