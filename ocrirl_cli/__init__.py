"""The `ocrirl` command line: parsing, progress and display. No mathematics lives here."""
