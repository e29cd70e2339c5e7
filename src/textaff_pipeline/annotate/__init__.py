"""`textaff annotate`: the manual annotation web tool (section 4.1 of the paper).

- `clips`: what the page shows per clip (narration and context, F_obs, F_inter, the 1 s window
  after t_inter), read from a run folder or decoded from a source;
- `store`: the annotation file (atomic appends, resume, corrections, `--shard i/n`);
- `app`: the Flask application (validation, the converted preview, the static page).
"""
