"""The hypes files shipped with revqom-plugin, installed as the package data ``revqom_plugin.hypes_yaml``.

This folder stays at the top of the source tree for users; ``setup.py`` maps it into the
package, so ``revqom_plugin.shipped_hypes`` finds the same files in a checkout, an
editable install and an installed wheel.
"""
