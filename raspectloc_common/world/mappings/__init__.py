"""Shipped model-name -> material mapping files (package data; see ``world.mapping``)."""
