"""The viser app (`vla-sct app`): step an episode live in the browser, see why SCT acted, tune it.

It only draws and handles input: episodes run in `sct_core.runner` and reach the page as
`StepRecord`s through the `EpisodeObserver` protocol (`app.view.AppView`).
"""
