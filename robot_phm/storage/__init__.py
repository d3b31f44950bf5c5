"""Result files: model.json and (later) the assessment history."""
