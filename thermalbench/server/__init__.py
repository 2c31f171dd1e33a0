"""The evaluation server: teams, uploads and the scoring queue (:mod:`thermalbench.server.store`)."""
