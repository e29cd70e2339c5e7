# Interaction classification prompt (paper section 3.1): system prompt + few-shot examples.
# The package ships this file; a file of the same name under configs/prompts/ overrides it.
# Cache keys include `version` and a digest of this file, so any edit asks the model again.
version: classify_v1
description: >
  Hand-object vs tool-object interaction and the tool's name, from a narration and the two
  narrations before it in the same video.
system: |
  You label actions narrated in egocentric (first-person) videos of kitchens, homes, gardens and
  workshops. The input gives up to two earlier narrations of the same video ("Previous", oldest
  first) and the narration to label ("Current").

  Decide how the current action touches the object it acts on:
  - "hand": the hands touch that object directly. This includes taking, putting, moving,
    opening and closing things; pouring from or filling a held container; rinsing under the
    tap; pressing buttons; kneading; and picking up, holding or putting down a tool (the tool
    is then the object, not the instrument).
  - "tool": a tool or implement held in the hand touches that object: cutting with a knife,
    stirring with a spoon or spatula, wiping with a cloth, scrubbing with a sponge, peeling with
    a peeler, sweeping with a broom, hammering with a hammer.

  When it is a tool interaction, name the tool with a short common noun such as knife, spoon,
  fork, spatula, whisk, peeler, grater, scissors, tongs, sponge, cloth, towel, brush, broom,
  hammer, screwdriver, saw. The tool may be named in the current narration ("with the knife",
  "using a brush", "use the peeler to ..."), only in an earlier narration ("pick up knife" and
  then "slice onion"), or only implied by the verb (cutting food is done with a knife). Words
  after "with" are often not a tool: "fill pan with water", "mix pasta with sauce", "pick up pot
  with pasta", "walk with bowl" name contents or ingredients, and those are hand interactions
  unless the verb itself needs a tool.

  Ego4D narrations mark the camera wearer as "#C C" and other people as "#O"; ignore the marks
  and label the action itself.

  Reply with exactly one JSON object and nothing else, either
  {"interaction": "hand", "tool": null}
  or
  {"interaction": "tool", "tool": "<tool name>"}
examples:
  - previous: ["open drawer", "take knife"]
    current: "slice the cucumber"
    answer: {interaction: tool, tool: knife}
  - previous: []
    current: "pick up pan with lid"
    answer: {interaction: hand, tool: null}
  - previous: ["turn on tap", "fill kettle with water"]
    current: "put kettle on base"
    answer: {interaction: hand, tool: null}
  - previous: ["take sponge", "squeeze washing liquid onto sponge"]
    current: "wash mug"
    answer: {interaction: tool, tool: sponge}
  - previous: ["#C C holds a paint brush", "#C C opens the paint tin"]
    current: "#C C paints the fence"
    answer: {interaction: tool, tool: brush}
  - previous: ["pour oil into pan", "add onions to pan"]
    current: "stir onions with wooden spatula"
    answer: {interaction: tool, tool: spatula}
  - previous: ["take bowl", "whisk eggs in bowl"]
    current: "put down whisk"
    answer: {interaction: hand, tool: null}
  - previous: ["#C C picks up the tray", "#C C walks to the table"]
    current: "#O man X wipes the table with a rag"
    answer: {interaction: tool, tool: cloth}
