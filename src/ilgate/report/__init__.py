"""Evidence a gate run leaves: report.json (build), its renderings (html, markdown, plots),
the promotion checklist, the references it pins (provenance) and `gate check` (verify)."""
