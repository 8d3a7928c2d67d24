"""Datasets and trainers for the dimsam learned models (`dimsam train ...`)."""
