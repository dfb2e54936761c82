"""Services every layer may use: whole-or-absent output files, chunked simulation with
progress, and Meshcat recording to a self-contained HTML replay. Imports nothing of the
package (the bottom layer)."""
