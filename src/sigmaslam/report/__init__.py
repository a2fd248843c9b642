"""The self-contained HTML report (:mod:`.html`) and its builders for planar SLAM runs (:mod:`.planar`)."""
